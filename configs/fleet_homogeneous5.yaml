# Homogeneous swarm: 5 identical survey quads (scan width 40 m, 12 m/s).
# Units: degrees (WGS84), metres, seconds, m/s. Every kinetic parameter (KP1..KP10) is a number
# (fixed) or {min, max, default} (tunable by the optimiser within the drone's real capability).
home: {lat: 50.4501, lon: 30.5234, alt: 0}   # the swarm's entry point p0 (launch/home)
altitude_m: 40                              # mission altitude above home
sidelap: 0.05                               # fraction of scan width overlapped between lanes
recipes:
  survey:                                   # one quad type for the whole swarm
    perception_radius_m: 200                # KP1 R
    speed_mps: {min: 4, max: 12, default: 12}      # KP2 Vn
    min_speed_mps: 2                        # KP3 Vmin
    max_speed_mps: 15                       # KP4 Vmax (physical)
    cohesion: 0.2                           # KP5 c1
    alignment: 0.3                          # KP6 c2
    separation: 1.0                         # KP7 c3
    random_steering: 0.02                   # KP8 c4
    self_propulsion: 0.5                    # KP9 c5
    scan_width_m: {min: 32, max: 48, default: 40}  # KP10 s
    endurance_s: 1800
    accel_mps2: 3.0
    climb_rate_mps: 3.0
    corner_tolerance_m: 2.0
    cruise_power_w: 400
vehicles:
  - {id: uav1, recipe: survey, connection: "udpin://0.0.0.0:14541"}
  - {id: uav2, recipe: survey, connection: "udpin://0.0.0.0:14542"}
  - {id: uav3, recipe: survey, connection: "udpin://0.0.0.0:14543"}
  - {id: uav4, recipe: survey, connection: "udpin://0.0.0.0:14544"}
  - {id: uav5, recipe: survey, connection: "udpin://0.0.0.0:14545"}
