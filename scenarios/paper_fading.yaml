# The paper scenario (scenarios/paper.yaml) in the instantaneous-CSI regime of the earlier SPEC:
# P2 and the delivered rate both use the slot's Rician/Rayleigh |g_k|^2 (perfect per-slot CSI);
# about a third of the slots then cannot meet every user's QoS wherever the UAV flies.
# Everything else is paper.yaml; its robustness study compares the regimes.
name: paper_fading
description: The paper scenario with instantaneous CSI (P2 and the rate on the slot's |g|^2), SPEC 4.
seed: 0
device: cpu
dtype: float32

world:
  area_m: [300.0, 300.0]        # A = [0, 300] x [0, 300] m^2
  dt_s: 1.0                     # 1 s resolution
  horizon_slots: 120            # 120 s

city:
  name: itu_p1410               # regular grid from ITU-R P.1410 urban statistics
  params: {alpha: 0.3, beta: 500.0, gamma_m: 15.0, seed: 7}

users:
  num_users: 22                 # K = 3 groups x 4 + 10 individuals
  num_groups: 3
  group_size: 4
  mobility:
    name: hybrid_rpgm
    params:
      speed_max_mps: 2.0        # r_d^max
      deviation: random_walk    # members' deviation walks (SPEC 2); "resample" = literal eq. (2)
      deviation_max_m: 20.0
      membership:
        name: distance_probabilistic
        params: {radius_m: 20.0, p_join: 0.5, p_leave: 0.5}   # d_g, p_join, p_leave

uav:
  count: 1
  altitude_m: 100.0             # H
  speed_max_mps: 16.0           # v_max
  init: kmeans                  # q[1] = k-means centre of the users

channel:
  los: {name: geometric}        # exact prism LoS of Section II-C
  model:                        # path loss and fading of Section II-B: the plugin's params
    name: rician_rayleigh
    params: {beta0_db: -50.0, alpha_los: 2.2, alpha_nlos: 3.5, kappa_db: 10.0}
  noise_psd_dbm_per_hz: -170.0
  csi: instantaneous            # perfect per-slot CSI: the regime before issue 11

allocation:
  allocator: {name: qos_heuristic}
  bandwidth_max_hz: 20.0e6
  power_max_w: 2.0
  rate_min_bps: 1.0e6
  fronthaul_bps: 500.0e6

reward:
  name: paper                   # eq. (14), rates in Mbps
  params:
    epsilon_mbps: 0.01
    qos_weight: 1.0             # lambda, per Mbps of shortfall below R_min
    fronthaul_weight: 1.0       # eta, per Mbps above C_f
    action_weight: 0.001        # mu, per m^2 of displacement
    penalty_form: shortfall     # or "literal": [R_min + s_k - R_k]^+
    terminate_on_infeasible: false
    scale: 0.05                 # keeps returns near unit scale for PPO's value function

# What the learned planner observes (SPEC 5): eq. (13) plus the one-step look-ahead map, the
# expected reward of candidate moves computed with the scenario's own LoS model. On eq. (13)
# alone PPO stays at the hover baseline (docs/learning.md); `ppo_eq13` keeps that row.
observation:
  frame: absolute
  lookahead:
    enabled: true
    num_directions: 8
    step_fractions: [0.5, 1.0, 2.0, 4.0]  # greedy's candidates and two rings beyond one slot
    allocator: null                   # the scenario's own (qos_heuristic)
    best_move: true                   # also the map's decision: its best open candidate,
    pursue_far: true                  # a far one pursued at v_max (= the greedy_far planner)

# PPO learns a correction to the look-ahead's decision (docs/learning.md): the raw action is
# added to the best move, and a correction shorter than half the disc is no correction at all,
# so where PPO has nothing to add it flies greedy exactly instead of jittering around it.
action:
  mode: residual
  deadzone: 0.5

# Budgets sized so that the whole job fits in ~20 minutes on a 2-core CPU (measured: README).
train:
  num_envs: 128
  init_noise_std: 0.3           # explore around the look-ahead's decision, not across the area
  zero_init_actions: true       # the untrained policy is the look-ahead's decision (greedy)
  iterations: 150               # = paper.yaml with channel.csi=instantaneous (docs/learning.md)
  torch_threads: 1              # as fast as 2 here, and 2 threads slow down ~50x on a busy machine

evaluation:                     # the planner comparison
  seed_start: 10000             # held-out seeds 10000..10099 (training never sees them)
  num_seeds: 100
  num_envs: 100
  planners: [{name: ppo}, {name: ppo_eq13}, {name: kmeans_hover}, {name: centroid}, {name: greedy}, {name: greedy_far}, {name: random}]

# The paper's figures (Section V), run by the pipeline after training (aeronet.experiments.studies).
# Every policy is trained first (cached by config), then the evaluation cells run on --executor.
# `--quick` cuts every grid to its first 2 values, 2 seeds and 20-slot episodes, and skips the
# fine-tuning (the quick main / base policy is reused).
studies:
  fig3:                         # user/UAV trajectories over 120 s, buildings, join/leave; GIF
    type: trajectories
    params: {planner: ppo, baseline: kmeans_hover, num_seeds: 8, gif: true, gif_fps: 10, tail_slots: 15}
  fig4:                         # mean throughput over H x v_max; ppo = one policy per cell
    type: altitude_speed_grid
    params:
      altitudes_m: [50.0, 100.0, 150.0, 200.0, 250.0]
      speeds_mps: [5.0, 10.0, 20.0, 30.0, 40.0]
      planners: [ppo, greedy]
      num_seeds: 8
      finetune: true            # each cell fine-tunes the main policy (same observation size)
      train_iterations: 8       # ... for this many PPO iterations (25 cells)
  fig5:                         # allocators on identical channels: (a) C_f = 500 Mbps, (b) a C_f sweep
    type: allocation_comparison
    params:
      fronthaul_bps: [500.0e6, 200.0e6, 150.0e6, 100.0e6]   # panel (b): a sweep to a cap that binds
      allocators: [qos_heuristic, dual_ascent, exact]   # dual_ascent = the paper's benchmark
      trajectory_planner: centroid
      num_seeds: 4
  fig6:                         # throughput vs time per altitude, K = 20: one K = 20 policy from
    type: altitude_timeseries   # scratch at H = 100 m (= Fig. 7's K = 20), fine-tuned per altitude
    params: {altitudes_m: [60.0, 100.0, 150.0, 200.0, 300.0], num_users: 20, planner: ppo, num_seeds: 8, train_iterations: 60, finetune_iterations: 8}
  fig7:                         # throughput vs time per K, H = 100 m; one policy per K from scratch
    type: users_timeseries
    params: {num_users: [20, 30, 40, 50], altitude_m: 100.0, planner: ppo, num_seeds: 8, train_iterations: 60}
  robustness:                   # the planner comparison and each figure's headline number under other
    type: robustness            # regimes (reduced grids; aeronet/experiments/robustness.py)
    params:
      regimes:
        mean: []                                     # the scenario as it is (the paper's g-bar)
        instantaneous: [channel.csi=instantaneous]
        statistical: [channel.csi=statistical]
        alpha_nlos_3: [channel.model.params.alpha_nlos=3.0]
      planners: [ppo, greedy, kmeans_hover, centroid, random]
      num_seeds: 4
      finetune_iterations: 5    # the main policy fine-tuned per regime
      altitudes_m: [50.0, 100.0, 150.0, 200.0, 300.0]
      num_users: [20, 35, 50]
      sweep_seeds: 3
