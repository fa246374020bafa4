# 50-drone swarm: 10 of each heterogeneous type (same recipes as fleet_heterogeneous5.yaml).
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
  - {id: uav01, recipe: scout, connection: "udpin://0.0.0.0:14541"}
  - {id: uav02, recipe: mapper, connection: "udpin://0.0.0.0:14542"}
  - {id: uav03, recipe: survey, connection: "udpin://0.0.0.0:14543"}
  - {id: uav04, recipe: wide, connection: "udpin://0.0.0.0:14544"}
  - {id: uav05, recipe: heavy, connection: "udpin://0.0.0.0:14545"}
  - {id: uav06, recipe: scout, connection: "udpin://0.0.0.0:14546"}
  - {id: uav07, recipe: mapper, connection: "udpin://0.0.0.0:14547"}
  - {id: uav08, recipe: survey, connection: "udpin://0.0.0.0:14548"}
  - {id: uav09, recipe: wide, connection: "udpin://0.0.0.0:14549"}
  - {id: uav10, recipe: heavy, connection: "udpin://0.0.0.0:14550"}
  - {id: uav11, recipe: scout, connection: "udpin://0.0.0.0:14551"}
  - {id: uav12, recipe: mapper, connection: "udpin://0.0.0.0:14552"}
  - {id: uav13, recipe: survey, connection: "udpin://0.0.0.0:14553"}
  - {id: uav14, recipe: wide, connection: "udpin://0.0.0.0:14554"}
  - {id: uav15, recipe: heavy, connection: "udpin://0.0.0.0:14555"}
  - {id: uav16, recipe: scout, connection: "udpin://0.0.0.0:14556"}
  - {id: uav17, recipe: mapper, connection: "udpin://0.0.0.0:14557"}
  - {id: uav18, recipe: survey, connection: "udpin://0.0.0.0:14558"}
  - {id: uav19, recipe: wide, connection: "udpin://0.0.0.0:14559"}
  - {id: uav20, recipe: heavy, connection: "udpin://0.0.0.0:14560"}
  - {id: uav21, recipe: scout, connection: "udpin://0.0.0.0:14561"}
  - {id: uav22, recipe: mapper, connection: "udpin://0.0.0.0:14562"}
  - {id: uav23, recipe: survey, connection: "udpin://0.0.0.0:14563"}
  - {id: uav24, recipe: wide, connection: "udpin://0.0.0.0:14564"}
  - {id: uav25, recipe: heavy, connection: "udpin://0.0.0.0:14565"}
  - {id: uav26, recipe: scout, connection: "udpin://0.0.0.0:14566"}
  - {id: uav27, recipe: mapper, connection: "udpin://0.0.0.0:14567"}
  - {id: uav28, recipe: survey, connection: "udpin://0.0.0.0:14568"}
  - {id: uav29, recipe: wide, connection: "udpin://0.0.0.0:14569"}
  - {id: uav30, recipe: heavy, connection: "udpin://0.0.0.0:14570"}
  - {id: uav31, recipe: scout, connection: "udpin://0.0.0.0:14571"}
  - {id: uav32, recipe: mapper, connection: "udpin://0.0.0.0:14572"}
  - {id: uav33, recipe: survey, connection: "udpin://0.0.0.0:14573"}
  - {id: uav34, recipe: wide, connection: "udpin://0.0.0.0:14574"}
  - {id: uav35, recipe: heavy, connection: "udpin://0.0.0.0:14575"}
  - {id: uav36, recipe: scout, connection: "udpin://0.0.0.0:14576"}
  - {id: uav37, recipe: mapper, connection: "udpin://0.0.0.0:14577"}
  - {id: uav38, recipe: survey, connection: "udpin://0.0.0.0:14578"}
  - {id: uav39, recipe: wide, connection: "udpin://0.0.0.0:14579"}
  - {id: uav40, recipe: heavy, connection: "udpin://0.0.0.0:14580"}
  - {id: uav41, recipe: scout, connection: "udpin://0.0.0.0:14581"}
  - {id: uav42, recipe: mapper, connection: "udpin://0.0.0.0:14582"}
  - {id: uav43, recipe: survey, connection: "udpin://0.0.0.0:14583"}
  - {id: uav44, recipe: wide, connection: "udpin://0.0.0.0:14584"}
  - {id: uav45, recipe: heavy, connection: "udpin://0.0.0.0:14585"}
  - {id: uav46, recipe: scout, connection: "udpin://0.0.0.0:14586"}
  - {id: uav47, recipe: mapper, connection: "udpin://0.0.0.0:14587"}
  - {id: uav48, recipe: survey, connection: "udpin://0.0.0.0:14588"}
  - {id: uav49, recipe: wide, connection: "udpin://0.0.0.0:14589"}
  - {id: uav50, recipe: heavy, connection: "udpin://0.0.0.0:14590"}
