# Checkers (VDN's credit-assignment probe, thesis §3.6.4). No battles: the win rate is not logged.
name: checkers
map: null
num_envs: 8
max_steps: 100
