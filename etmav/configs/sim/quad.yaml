# The simulated PX4 SITL multirotor (etmav sim --config configs/sim/quad.yaml).
# Every key is optional; the values below are the built-in defaults (PX4 SIH quad, PX4 SITL ports
# and stream profiles). Unknown keys are errors.

airframe:                      # PX4 SIH quadrotor (hover thrust m g / (4 T_max) = 0.4903)
  mass_kg: 1.0
  max_thrust_per_rotor_n: 5.0
  arm_length_m: 0.2
  inertia_kg_m2: [0.025, 0.025, 0.03]
  motor_time_constant_s: 0.05
  linear_drag_n_s_m: 1.0
  angular_drag_n_m_s_rad: 0.025
  yaw_torque_per_thrust_m: 0.0125
  gravity_m_s2: 9.80665

physics:
  rate_hz: 400                 # SIH lockstep rate
  rate_loop_ideal: false       # true: body rates follow the setpoint exactly (no rate loop)
  noise:                       # white sensor noise (HIGHRES_IMU); 0 = ideal
    accel_std_m_s2: 0.0
    gyro_std_rad_s: 0.0
    pos_std_m: 0.0
    vel_std_m_s: 0.0
  wind:
    mean_ned_m_s: [0.0, 0.0, 0.0]
    gust_std_m_s: 0.0
    gust_time_constant_s: 2.0

estimator:                     # what ESTIMATOR_STATUS reports (1 sigma, m); unset: the position
                               # noise above, at least 0.002 (a motion-capture EKF2's few mm)
  # horiz_accuracy_m: 0.002
  # vert_accuracy_m: 0.002

home:                          # the world NED origin on the ground (PX4 SITL's default home)
  lat_deg: 47.397742
  lon_deg: 8.545594
  alt_amsl_m: 488.0
  local_origin: vehicle        # LOCAL_POSITION_NED origin: each vehicle's spawn point (like PX4's
                               # EKF origin) or "world" (one frame for all vehicles)

network:
  host: 127.0.0.1
  onboard:                     # PX4's offboard link, "onboard" profile; instance i adds i to ports
    bind_port: 14580
    send_port: 14540
    rates_hz:                  # HEARTBEAT is always 1 Hz
      ATTITUDE: 100
      ATTITUDE_QUATERNION: 50
      HIGHRES_IMU: 50
      GLOBAL_POSITION_INT: 50
      LOCAL_POSITION_NED: 30
      ODOMETRY: 30
      ALTITUDE: 10
      ATTITUDE_TARGET: 10
      VFR_HUD: 10
      TIMESYNC: 10
      EXTENDED_SYS_STATE: 5
      ESTIMATOR_STATUS: 1
      SYS_STATUS: 5
      GPS_RAW_INT: 5
      SYSTEM_TIME: 1
      HOME_POSITION: 0.5
      BATTERY_STATUS: 0.5
    silent: []                 # streams never sent, whatever is asked (a topic nobody publishes)
    faults:                    # per direction: loss, burst_enter/burst_exit (Gilbert-Elliott),
      uplink:                  # delay_s, jitter_s (vehicle time), duplicate
        loss: 0.0
      downlink:
        loss: 0.0
  gcs:                         # the ground-station link, "normal" profile
    enabled: true
    bind_port: 18570
    send_port: 14550
    rates_hz:
      ATTITUDE: 15
      ATTITUDE_QUATERNION: 0
      HIGHRES_IMU: 0
      GLOBAL_POSITION_INT: 5
      LOCAL_POSITION_NED: 1
      ODOMETRY: 0
      ALTITUDE: 1
      ATTITUDE_TARGET: 2
      VFR_HUD: 4
      TIMESYNC: 10
      EXTENDED_SYS_STATE: 1
      ESTIMATOR_STATUS: 0.5
      SYS_STATUS: 1
      GPS_RAW_INT: 1
      SYSTEM_TIME: 1
      HOME_POSITION: 0.5
      BATTERY_STATUS: 0.5

params:                        # PX4 parameters at boot (MAV_SYS_ID is instance + 1; MPC_THR_HOVER
  COM_OF_LOSS_T: 1.0           # is the airframe's hover thrust unless set here, as on a mistuned PX4)
  COM_FAIL_ACT_T: 5.0
  COM_OBL_RC_ACT: 0
  NAV_RCL_ACT: 2
  COM_DISARM_LAND: 2.0
  COM_DISARM_PRFLT: 10.0
  MIS_TAKEOFF_ALT: 2.5
  MPC_LAND_SPEED: 0.7

spawn:
  spacing_m: 2.0               # vehicles beyond the list below line up along east
  vehicles:
    - pos_ned_m: [0.0, 0.0, 0.0]
      yaw_deg: 0.0
    - pos_ned_m: [0.0, 2.0, 0.0]
    # - airborne: true         # armed, in HOLD, with a consistent attitude and thrust
    #   pos_ned_m: [0.0, 4.0, -5.0]
    #   vel_ned_m_s: [0.5, 0.0, 0.0]
    #   accel_ned_m_s2: [0.0, 0.2, 0.0]

run:
  vehicles: 1
  speed: 1.0
  seed: 0
