# CRAR hyperparameters in rl-baselines3-zoo's format (one key per environment id, plus "default").
# Package data of sb3_crar (shipped in the wheel): `python -m sb3_crar.zoo train|optimize` uses it when no -conf
# is given; any zoo run can be given `-conf <this file>` once "crar" is registered (see sb3_crar/zoo.py).
#
# Paper settings (François-Lavet et al., AAAI 2019, and the reference code): RMSprop (CRAR's default optimizer),
# learning rate 5e-4, batch 32, training discount 0.9, target refresh every 1000 gradient steps;
# learning rate x 0.9 every 2000 gradient steps (catcher and simple maze, the appendix's; the reference code's
# simple maze uses 5000), constant (key maze).
# The paper's data come from a random behaviour policy: exploration_initial_eps = exploration_final_eps = 1.
# learning_rate accepts the zoo's schedule strings: "lin_5e-4" decays linearly from 5e-4 to 0.

# Catcher: online, random behaviour policy, replay memory, 3-D abstract state; greedy evaluation
# ("catches the ball all the time after 50k training steps").
CRAR/Catcher-v0:
  n_timesteps: !!float 5e4
  policy: 'CnnPolicy'
  learning_rate: !!float 5e-4
  lr_decay_factor: 0.9
  lr_decay_interval: 2000
  buffer_size: 50000
  learning_starts: 100
  batch_size: 32
  gamma: 0.9
  target_update_interval: 1000
  exploration_initial_eps: 1.0
  exploration_final_eps: 1.0
  loss_weights:
    successive_pairs: 0.2
  planning_depth: 0
  policy_kwargs: "dict(latent_dim=3)"

# Simple maze: no reward, never terminates; the paper trains 100k gradient steps on 5000 random transitions
# (10 episodes of 500 steps from the doorway). Here: a 5000-transition memory filled first by the random policy,
# then refreshed by the same random policy, 2-D abstract state.
CRAR/SimpleMaze-v0:
  n_timesteps: !!float 1.05e5
  policy: 'CnnPolicy'
  learning_rate: !!float 5e-4
  lr_decay_factor: 0.9
  lr_decay_interval: 2000  # the paper's appendix (the reference code: 5000)
  buffer_size: 5000
  learning_starts: 5000
  batch_size: 32
  gamma: 0.9
  target_update_interval: 1000
  exploration_initial_eps: 1.0
  exploration_final_eps: 1.0
  loss_weights:
    successive_pairs: 0.2
  planning_depth: 0
  policy_kwargs: "dict(latent_dim=2)"

# Key maze: 2e5 random transitions collected first, constant learning rate, structured abstract state
# (3 x 8 x 8), beta = 1 (with beta = lr/5 the agent was reported not to learn), planning depth 3.
# 5e5 gradient steps = 250 "epochs" of 2000 gradient steps.
CRAR/KeyMaze-v0:
  n_timesteps: !!float 7e5
  policy: 'CnnPolicy'
  learning_rate: !!float 5e-4
  buffer_size: 200000
  learning_starts: 200000
  batch_size: 32
  gamma: 0.9
  target_update_interval: 1000
  exploration_initial_eps: 1.0
  exploration_final_eps: 1.0
  loss_weights:
    successive_pairs: 1.0
  planning_depth: 3
  planning_branching: 2
  policy_kwargs: "dict(latent_channels=3)"

# CartPole: not in the paper; epsilon-greedy exploration decaying to 0.04, long-horizon discount,
# a 4-D abstract state, a linearly decaying learning rate and a target refresh every 100 gradient steps.
# Measured (seed 0, 10 deterministic evaluation episodes every 5000 steps): return ~90-120 up to 35k steps,
# 219 at 40k, 500 (the maximum) at 45k and 50k. Like DQN on CartPole it is seed-dependent and can be unstable:
# `enjoy --load-best` plays the best evaluated model.
CartPole-v1:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  learning_rate: lin_1e-3
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 64
  gamma: 0.99
  train_freq: 4
  gradient_steps: 4
  target_update_interval: 100
  exploration_fraction: 0.16
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.04
  planning_depth: 0
  policy_kwargs: "dict(latent_dim=4)"

# MiniGrid (not in the paper; pip install "sb3-crar[minigrid]"): the full grid as RGB images, 8 pixels per cell
# (crar_envs.MiniGridPixels: MiniGrid's RGBImgObsWrapper + ImgObsWrapper, channel-first), 7 discrete actions, reward
# 1 - 0.9 * steps / max_steps on reaching the goal, else 0. Based on: rl-baselines3-zoo's MiniGrid entries (its
# PPO ones: 1e5 steps for the 5x5 grids, 5e6 for FourRooms; its DQN file has no MiniGrid entry), train_freq 4 as in
# its DQN Atari entry, RMSprop 5e-4 and batch 32 as in the paper. gamma 0.9 (the paper's, not the zoo PPO's 0.99):
# with 0.99 the Q-values of neighbouring actions differ by about 1 %, and neither CRAR nor DQN learned DoorKey-5x5 in
# 100k steps (results/minigrid_gamma099, seed 0); with 0.9, SB3's DQN with its own CnnPolicy solves Empty-5x5 within
# 8k steps (python -m examples.minigrid --algo dqn_sb3). The target is refreshed every 250 gradient steps (1000 environment
# steps), and epsilon decays from 1 to 0.05 over 30 % of the run: the Atari entry's 1000 gradient steps and 10 %
# left too few target refreshes and too little exploration in 1e5 steps. The encoder is CRARCnnEncoder with
# NatureCNN's strided convolutions (convs='nature'): with the paper's stride-1 trunk, 40x40x3 images made CRAR
# about 7x slower per step than DQN with NatureCNN. An 8-feature abstract state, planning depth 1.
# python -m examples.minigrid compares CRAR with DQN on these settings (results in docs/results.md).
MiniGrid-Empty-8x8-v0: &minigrid-defaults
  env_wrapper:
    - crar_envs.MiniGridPixels:
        tile_size: 8
  n_timesteps: !!float 1e5
  policy: 'CnnPolicy'
  learning_rate: !!float 5e-4
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 32
  gamma: 0.9
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 250
  exploration_fraction: 0.3
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  planning_depth: 1
  policy_kwargs: "dict(latent_dim=8, features_extractor_kwargs=dict(convs='nature'))"

MiniGrid-DoorKey-5x5-v0:
  <<: *minigrid-defaults

# 19x19 cells: 4 pixels per cell (76x76 images) keeps the replay buffer at about 1.7 GB.
MiniGrid-FourRooms-v0:
  <<: *minigrid-defaults
  env_wrapper:
    - crar_envs.MiniGridPixels:
        tile_size: 4
  n_timesteps: !!float 1e6

# 7x3 cells: a key, a locked door and a ball to pick up behind it (270 steps an episode); the zoo's PPO entry trains
# 5e5 steps. 12 pixels per cell (36x84 images): NatureCNN's convolutions need 36 rows.
MiniGrid-KeyCorridorS3R1-v0:
  <<: *minigrid-defaults
  env_wrapper:
    - crar_envs.MiniGridPixels:
        tile_size: 12
  n_timesteps: !!float 2e5

# Any other environment with vector observations and discrete actions: the paper's settings, epsilon-greedy.
# (Image observations: pass `-params policy:CnnPolicy`.)
default:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  learning_rate: !!float 5e-4
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 32
  gamma: 0.9
  target_update_interval: 1000
  exploration_fraction: 0.1
  exploration_final_eps: 0.05
  planning_depth: 1
  policy_kwargs: "dict(latent_dim=3)"
