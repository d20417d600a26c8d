# MicroBattle (torchrl_statebelief.envs.microbattle), the SMAC-like env.
name: microbattle
map: 3m                  # any of torchrl_statebelief.envs.microbattle.available_maps()
num_envs: 8              # battles stepped together by the training collector
state_last_action: true  # "state" ends with every agent's last action one-hot (SMAC's default)
timeout_is_truncation: false  # SMAC: a time-out is a terminal defeat
enemy_ai: null          # null: the map's own (closest for the built-in maps) | closest | smax (MapSpec.enemy_ai)
