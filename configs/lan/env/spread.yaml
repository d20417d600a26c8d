# Partially observable MPE simple_spread [MPE; Thesis §3.6.7, Fig. 3.8]: n agents cover n landmarks in a world
# scaled to keep the 3-agent density; each agent sees the entities within obs_radius (the thesis gives no radius:
# 0.8 here, ours). No battles: the return is logged, not a win rate.
#   python trainers/lan_smac_like.py env=spread env.n_agents=6
name: spread
map: null
num_envs: 8
n_agents: 3
obs_radius: 0.8
max_steps: 25       # MPE's episode length
