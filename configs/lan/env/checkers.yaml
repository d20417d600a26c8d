# Checkers, the credit-assignment probe [VDN; Thesis §3.6.4, Fig. 3.6]. No battles: the win rate is not logged.
name: checkers
map: null
num_envs: 8
max_steps: 100
