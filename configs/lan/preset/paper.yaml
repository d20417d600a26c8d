# @package _global_
# [Thesis §3.6.2, Table 3.2] (PyMARL's protocol [PyMARL; SMAC]): 2M steps, one env, 5000-episode buffer, 32 episodes
# per batch, 2 updates per episode, target copy every 200 updates, eps 1 -> 0.05 over 50k steps,
# Adam 5e-4, grad-norm clip 10, 32 greedy evaluation episodes every 10k steps.
env:
  num_envs: 1
collector:
  total_frames: 2000000
  frames_per_batch: 8
exploration:
  eps_init: 1.0
  eps_end: 0.05
  annealing_frames: 50000
buffer:
  capacity: 5000
  batch_size: 32
optim:
  lr: 5.0e-4
  max_grad_norm: 10.0
  updates_per_episode: 2.0
  target_update_interval: 200
eval:
  every: 10000
  episodes: 32
checkpoint_every: 100000
