# Heterogeneous swarm: 5 drone types, scan widths 20-60 m, speeds 8-15 m/s.
# Units: degrees (WGS84), metres, seconds, m/s. Every kinetic parameter (KP1..KP10) is a number
# (fixed) or {min, max, default} (tunable by the optimiser within the drone's real capability).
home: {lat: 50.4501, lon: 30.5234, alt: 0}   # the swarm's entry point p0 (launch/home)
altitude_m: 40                              # mission altitude above home
sidelap: 0.05                               # fraction of scan width overlapped between lanes
recipes:
  scout:                                    # small fast quad, narrow camera footprint
    perception_radius_m: 150                # KP1 R
    speed_mps: {min: 5, max: 15, default: 15}      # KP2 Vn: cruises at the fastest speed its sensor allows
    min_speed_mps: 2                        # KP3 Vmin
    max_speed_mps: 18                       # KP4 Vmax (physical)
    cohesion: {min: 0.05, max: 0.5, default: 0.2}  # KP5 c1
    alignment: {min: 0.1, max: 0.6, default: 0.3}  # KP6 c2
    separation: {min: 0.5, max: 5, default: 1.0}   # KP7 c3
    random_steering: 0.02                   # KP8 c4
    self_propulsion: 0.6                    # KP9 c5
    scan_width_m: {min: 16, max: 24, default: 20}  # KP10 s
    endurance_s: 1500
    accel_mps2: 4.0
    climb_rate_mps: 4.0
    cruise_power_w: 250
  mapper:
    perception_radius_m: 180
    speed_mps: {min: 5, max: 13, default: 13}
    min_speed_mps: 2
    max_speed_mps: 16
    cohesion: {min: 0.05, max: 0.5, default: 0.2}
    alignment: {min: 0.1, max: 0.6, default: 0.3}
    separation: {min: 0.5, max: 5, default: 1.0}
    random_steering: 0.02
    self_propulsion: 0.5
    scan_width_m: {min: 24, max: 36, default: 30}
    endurance_s: 1800
    accel_mps2: 3.5
    climb_rate_mps: 3.5
    cruise_power_w: 350
  survey:
    perception_radius_m: 200
    speed_mps: {min: 4, max: 12, default: 12}
    min_speed_mps: 2
    max_speed_mps: 15
    cohesion: {min: 0.05, max: 0.5, default: 0.2}
    alignment: {min: 0.1, max: 0.6, default: 0.3}
    separation: {min: 0.5, max: 5, default: 1.0}
    random_steering: 0.02
    self_propulsion: 0.5
    scan_width_m: {min: 32, max: 48, default: 40}
    endurance_s: 2100
    accel_mps2: 3.0
    climb_rate_mps: 3.0
    cruise_power_w: 400
  wide:
    perception_radius_m: 220
    speed_mps: {min: 4, max: 10, default: 10}
    min_speed_mps: 1.5
    max_speed_mps: 13
    cohesion: {min: 0.05, max: 0.5, default: 0.2}
    alignment: {min: 0.1, max: 0.6, default: 0.3}
    separation: {min: 0.5, max: 5, default: 1.0}
    random_steering: 0.02
    self_propulsion: 0.4
    scan_width_m: {min: 40, max: 60, default: 50}
    endurance_s: 2400
    accel_mps2: 2.5
    climb_rate_mps: 3.0
    cruise_power_w: 500
  heavy:                                    # large hexacopter, wide sensor, slow
    perception_radius_m: 250
    speed_mps: {min: 3, max: 8, default: 8}
    min_speed_mps: 1
    max_speed_mps: 11
    cohesion: {min: 0.05, max: 0.5, default: 0.2}
    alignment: {min: 0.1, max: 0.6, default: 0.3}
    separation: {min: 0.5, max: 5, default: 1.0}
    random_steering: 0.01
    self_propulsion: 0.4
    scan_width_m: {min: 48, max: 72, default: 60}
    endurance_s: 2400
    accel_mps2: 2.0
    climb_rate_mps: 2.5
    cruise_power_w: 650
vehicles:
  - {id: uav1, recipe: scout, connection: "udpin://0.0.0.0:14541"}
  - {id: uav2, recipe: mapper, connection: "udpin://0.0.0.0:14542"}
  - {id: uav3, recipe: survey, connection: "udpin://0.0.0.0:14543"}
  - {id: uav4, recipe: wide, connection: "udpin://0.0.0.0:14544"}
  - {id: uav5, recipe: heavy, connection: "udpin://0.0.0.0:14545"}
