# The first rung of the learning ladder (not the paper): the paper world, but the reward is
# -distance to a fixed point. PPO on eq. (13) must learn to fly there within a few dozen
# iterations (60 here); `tests/test_learning_ladder.py` checks it. If this fails, the learner's plumbing
# is broken, whatever the radio does.
name: sanity_fly_to_point
description: Fly one UAV to (250, 250) m over the paper city (a learning sanity check).
seed: 0
device: cpu
dtype: float32

world: {area_m: [300.0, 300.0], dt_s: 1.0, horizon_slots: 40}
city:
  name: itu_p1410
  params: {alpha: 0.3, beta: 500.0, gamma_m: 15.0, seed: 7}
users: {num_users: 4, num_groups: 0, group_size: 1}
uav: {count: 1, altitude_m: 100.0, speed_max_mps: 16.0, init: random}
allocation:
  allocator: {name: equal}
reward:
  name: fly_to_point
  params: {target_m: [250.0, 250.0]}
train:
  num_envs: 64
  num_steps_per_env: 16
  iterations: 60
  torch_threads: 1
evaluation:
  num_seeds: 16
  num_envs: 16
  planners: [{name: ppo}, {name: random}]
