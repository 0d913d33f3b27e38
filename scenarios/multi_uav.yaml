# Three UAVs share a larger city and 60 users (the paper's "multi-UAV extension"). Each user is
# served by one UAV (strongest large-scale gain); each UAV allocates its own 20 MHz, 2 W and
# fronthaul cap to its own users; UAVs keep 40 m apart. PPO trains the three agents with
# parameter sharing (one policy, three rows per world).
name: multi_uav
description: Three UAVs at 100 m over a seeded ITU-R P.1410 city, 60 mobile users.
seed: 0
device: cpu
dtype: float32

world:
  area_m: [500.0, 500.0]
  dt_s: 1.0
  horizon_slots: 120

city:
  name: itu_p1410
  params: {alpha: 0.3, beta: 500.0, gamma_m: 15.0, seed: 11}

users:
  num_users: 60                 # 6 groups of 5 + 30 individuals
  num_groups: 6
  group_size: 5
  mobility:
    name: hybrid_rpgm
    params:
      speed_max_mps: 2.0
      deviation: random_walk
      deviation_max_m: 20.0
      membership:
        name: distance_probabilistic
        params: {radius_m: 20.0, p_join: 0.5, p_leave: 0.5}

uav:
  count: 3
  altitude_m: 100.0
  speed_max_mps: 16.0
  min_separation_m: 40.0
  init: kmeans                  # k-means of the users with k = 3
  association: {name: strongest_gain}

channel:
  los: {name: geometric}
  model:                        # path loss and fading of Section II-B: the plugin's params
    name: rician_rayleigh
    params: {beta0_db: -50.0, alpha_los: 2.2, alpha_nlos: 3.5, kappa_db: 10.0}
  noise_psd_dbm_per_hz: -170.0
  csi: instantaneous

allocation:
  allocator: {name: qos_heuristic}
  bandwidth_max_hz: 20.0e6      # per UAV
  power_max_w: 2.0              # per UAV
  rate_min_bps: 1.0e6
  fronthaul_bps: 500.0e6        # per UAV

reward:
  name: paper
  # The task is cooperative: every UAV is paid the team's reward (the sum over UAVs). With
  # `own` (each UAV's users only) PPO's UAVs flee to the corners (docs/learning.md).
  params: {scale: 0.05, cooperation: team}

observation:                    # eq. (13) plus the look-ahead map (docs/learning.md), scored
  # with the scenario's own allocator at greedy's candidates and two rings beyond one slot;
  # the best move pursues the map's best candidate (= the greedy_far planner)
  lookahead: {enabled: true, step_fractions: [0.5, 1.0, 2.0, 4.0], allocator: null, best_move: true, pursue_far: true}

action:                         # PPO learns a correction to each UAV's look-ahead decision
  mode: residual
  deadzone: 0.5

train:
  num_envs: 64                  # x 3 UAVs = 192 policy rows
  iterations: 60                # starts at greedy (zero-initialised residual); ~6 s per iteration
  init_noise_std: 0.3
  zero_init_actions: true
  torch_threads: 1              # the batched simulator dominates; a second thread buys little

evaluation:
  num_seeds: 20
  num_envs: 20
  planners: [{name: ppo}, {name: ppo_eq13}, {name: kmeans_hover}, {name: centroid}, {name: greedy}, {name: greedy_far}, {name: random}]

studies:
  fig3:                         # trajectories of all three UAVs and the 60 users
    type: trajectories
    params: {planner: ppo, baseline: kmeans_hover, num_seeds: 4, gif: true, gif_fps: 10, tail_slots: 15}
  fig5:                         # the allocators on the channels of the three cells
    type: allocation_comparison
    params:
      fronthaul_bps: [500.0e6, 200.0e6]
      allocators: [qos_heuristic, dual_ascent, exact]
      trajectory_planner: centroid
      num_seeds: 2
