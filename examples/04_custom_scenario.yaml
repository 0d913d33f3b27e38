# A custom scenario: only what differs from the defaults needs to be written (every key is
# validated; a typo is an error naming the key and the known ones). Run it with
#   python -m aeronet.run examples/04_custom_scenario.yaml --quick
name: custom_two_blocks
description: Two explicit buildings, 12 users, a faster UAV at 150 m, the exact allocator.
world: {area_m: [200.0, 200.0], horizon_slots: 60}
city:
  name: explicit
  params:
    buildings:
      - {rect: [40, 40, 80, 90], height_m: 45}
      - {footprint: [[120, 120], [170, 120], [170, 140], [140, 140], [140, 180], [120, 180]], height_m: 30}
users:
  num_users: 12
  num_groups: 2
  group_size: 3
uav: {altitude_m: 150.0, speed_max_mps: 25.0}
channel: {model: {name: rician_rayleigh, params: {kappa_db: 6.0}}}
allocation:
  allocator: {name: exact}
  fronthaul_bps: 200.0e6
train: {iterations: 30, num_envs: 64}
evaluation: {num_seeds: 10, num_envs: 10}
