# A first flight on a real vehicle, tethered (docs/real-vehicle.md, "The first tethered flight"):
# take off from where it stands to 1 m, move 0.3 m, hold, 8 s, land. The docking's tuned
# controller, setpoint and estimation sections; tighter limits and a start that is stated (never
# `spawn: random` on a real vehicle). PX4's local frame: NED metres from where its estimator
# started. Fly it in the simulator first: etmav sitl --config tethered --speed 2
# The service's scenario: etmav config copy tethered /etc/etmav/scenario.yaml
controller:                     # per axis: the paper's dual-mode MPC (its section V values)
  Q: [[1, 0, 0], [0, 1.0e-2, 0], [0, 0, 1.0e-4]]
  R: 1.0
  eps_bar: 0.1                  # U2 = {x'Px < eps_bar}
  eps: 0.05                     # U1 = {x'Px > eps}
  delta: 0.05                   # send-on-delta threshold on |x - x*(tau)|_W
  tau_bar: 1.0                  # LQR timer [s]
  timer_margin_s: 1.0e-4
  jump_rule: deterministic
  trigger_weights: [1, 1, 0.2]  # weights of (p, v, a) in the trigger's norm: an acceleration
                                # error counts a fifth (the rotors' and the attitude's lag make
                                # 0.1 m/s^2 of it at every thrust change in real air; at weight 1
                                # it fired the trigger several times a second; the smallest
                                # weight Assumption 2 allows here is about 0.15)
vehicle:
  model: per_axis               # three independent triple integrators (n, e, d)
  max_jerk_m_s3: [1.0, 1.0, 1.0]
setpoint:
  rate_hz: 50                   # SET_ATTITUDE_TARGET stream (PX4 needs >= 2 Hz)
  mode: rates                   # rates: body rates + thrust, the paper's (15) fed forward, the
                                # attitude loop closed here, over the link; attitude: quaternion +
                                # thrust, PX4 closes it onboard (for links of 50 ms and more one
                                # way; no rate feed-forward: attitude_lead_s)
  hover_thrust: autopilot       # MPC_THR_HOVER read from the autopilot, or a number in (0, 1)
  attitude_gain_1_s: 8.0        # turns the thrust axis toward the planned one (0: feed-forward only);
                                # closed over the link, so the rotors' lag is in the loop: at 12/s
                                # it oscillated at 2 Hz with a motor time constant of 0.1 s
  yaw_gain_1_s: 2.0             # holds the heading
  rate_lead_s: 0.07             # rate feed-forward taken this far ahead (the rate loop's lag)
  thrust_lead_s: 0.04           # thrust magnitude taken this far ahead (the rotors' lag)
  attitude_lead_s: 0.15         # mode attitude: the attitude this far ahead (1 / MC_ROLL_P)
                                # (each on top of half a setpoint period: a setpoint is held)
  linear_drag_1_s: 1.0          # airframe drag / mass (PX4 SIH: 1 N/(m/s), 1 kg), compensated
limits:
  max_tilt_deg: 15              # a first flight: far inside the 45 deg PX4 SIH's airframe
                                # allows; enough for 0.3 m in calm air, not for a gusty day
  max_roll_pitch_rate_deg_s: 180
  max_yaw_rate_deg_s: 60
  thrust_min: 0.05
  thrust_max: 0.9
estimation:
  acc_source: complementary     # thrust model corrected by HIGHRES_IMU
  position_source: any          # the autopilot's position from: any | vision | gps; vision or gps:
                                # the preflight reads EKF2_EV_CTRL / EKF2_GPS_CTRL / EKF2_HGT_REF
                                # and fails on a setting that does not fuse it (any reads none);
                                # ESTIMATOR_STATUS's accuracy must be a third of tolerance_m
  plan_acceleration: commanded  # the trigger and the plans take the acceleration the setpoints
                                # command (the attitude loop holds it), p and v measured
  disturbance_tau_s: 0.1        # the disturbance observer's d follows the IMU this fast (wind,
                                # a wrong mass, a wrong drag: fed forward through (15))
  acc_filter_tau_s: 1.0         # until our setpoints fly it, the IMU corrects the model this
                                # slowly (a launch starts from the estimated a)
  thrust_time_constant_s: 0.05  # rotors' lag in the thrust model (PX4 SIH: 0.05 s)
  filter: kalman                # p, v (and the fused a) filtered per axis; none: raw samples
  position_std_m: 0.005         # the autopilot's estimate's noise, and the filter's trust in it
  velocity_std_m_s: 0.01
  acceleration_std_m_s2: 0.05
  jerk_psd_m2_s5: 0.3           # how far the real jerk strays from the plan's (per Hz)
telemetry:
  rates_hz: {LOCAL_POSITION_NED: 50, ATTITUDE_QUATERNION: 50, HIGHRES_IMU: 50, EXTENDED_SYS_STATE: 5,
             ESTIMATOR_STATUS: 5}
  stale_after_s: 0.5            # older position/attitude -> stop streaming, HOLD
failsafes:                      # the flight's quality: each one ends it with `action`, exit 1
  action: land                  # hold | land
  floor_m: 0.5                  # never below this above the take-off point once above it (the
                                # flight at 1 m: the docking's 1 m floor would refuse it)
  tilt_margin_deg: 15           # measured tilt beyond limits.max_tilt_deg + this
  divergence_m: 0.5             # farther than this from the plan ...
  divergence_s: 0.5             # ... for longer than this
  max_latency_s: 0.15           # the link's one-way delay (half the TIMESYNC round trip)
session:
  prestream_s: 1.0              # setpoints streamed before OFFBOARD is requested
  heartbeat_timeout_s: 3.0      # no frame at all from the autopilot for this long: it is lost
  reconnect_window_s: 10.0      # ... and waited for this long before that is a failsafe
  connect_timeout_s: 30.0
  command_tries: 10             # 0.5 s apart (PX4's timing; PX4 and MAVSDK give up after 4): at
                                # 40 % loss each way a try is answered with p = 0.36, 4 fail 17 %
  end_action: land              # at the end of the scenario: hold | land
  signal_action: land           # on SIGINT/SIGTERM: hold | land
scenario:
  duration_s: 8.0               # checked at its end
  seed: 1                       # draws every `spawn: random`
  center_ned_m: [0.0, 0.0, -1.0]   # 1 m above the take-off point
  spawn_half_width: 1.0         # p - center, v, a uniform in [-1, 1] per component
  launch_s: 3.0                 # PX4 holds a spawned vehicle still: the random (p, v, a) is
                                # flown into along a quintic from rest before t = 0
  tolerance_m: 0.1              # reached: within this of the target at the end ...
  tolerance_m_s: 0.1            # ... and slower than this (else exit 3)
  max_range_m: 2.0              # a target farther than this is refused
vehicles:
  - name: tethered
    spawn: {ground_ne_m: [0.0, 0.0], start_ned_m: [0.0, 0.0, -1.0]}   # climbs to 1 m first
    target_ned_m: [0.3, 0.0, -1.0]
