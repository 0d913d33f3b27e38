# The paper's scenario (Qiu et al., "Online UAV Trajectory Planning Under QoS Constraints to
# Mobile Users in Urban Environments", Section V) over a city read from GeoJSON footprints
# (scenarios/data/city_block.geojson: WGS84 lon/lat, Polygons and a MultiPolygon, concave
# shapes, a courtyard, heights from `height`, `building:levels` or a default) instead of the
# P.1410 grid. Everything else is paper.yaml. Units are SI; names carry them.
name: geojson_city
description: One UAV at 100 m over a GeoJSON city block (OSM-style export), 22 mobile users.
seed: 0
device: cpu
dtype: float32

world:
  area_m: [300.0, 300.0]        # A = [0, 300] x [0, 300] m^2
  dt_s: 1.0                     # 1 s resolution
  horizon_slots: 120            # 120 s

city:
  name: geojson                 # footprints from an OpenStreetMap-style GeoJSON export
  params:
    path: data/city_block.geojson   # relative to this file
    origin: auto                # centre the footprints' bounding box in the area
    crop: true                  # clip footprints that stick out of the area
    default_height_m: 10.0      # buildings with neither height nor building:levels
    storey_height_m: 3.0        # metres per building:levels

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
  csi: mean                     # the paper's g-bar (SPEC 4); statistical | instantaneous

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
