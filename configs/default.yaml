# octscan default configuration: the paper's Section V parameters, and the setup choices of
# docs/interpretations.md where the paper is silent. Every key can be overridden with
#   octscan sim run --set section.key=VALUE   (VALUE is YAML: 3, 0.5, [1, 2], true, circle)
camera:
  width_px: 640
  height_px: 480
  fx_px: 320.0
  fy_px: 320.0
  cx_px: 319.5
  cy_px: 239.5
robot:
  bending_length_mm: 18.5          # s, Section II-A
  probe_length_mm: 25.0            # OCT probe beyond the bending section, Section II-A
  sheath_radius_mm: 0.5
  channel_position_mm: [-7.0, 5.0, 0.0]   # channel exit in the camera frame
  channel_axis: [0.17365, 0.0, 0.98481]  # 10 deg towards the image centre
  bending_tendon_offset_mm: 1.2
  endoscope_bending_length_mm: 185.0
  endoscope_tendon_offset_mm: 6.0
  # q = [alpha_rad, beta_rad, d_mm, q_x_mm, q_y_mm]
  q_min: [-4.71, -2.1, 0.0, -30.0, -30.0]
  q_max: [6.28, 2.1, 100.0, 30.0, 30.0]
  dq_max: [0.157, 0.157, 2.0, 2.0, 2.0]
  q_initial: [-3.14159, 0.9, 55.0, 0.0, 0.0]
control:
  weights: {orientation: 1.0, image: 1.0, depth: 1.0, camera: 1.0e-5, regularization: 1.0e-6,
            smoothing: 0.0}       # smoothing: damping of Delta q changes (not in the paper)
  eta: {no_object_mm: 2.0, near_mm: 0.2, contact_mm: null}   # null: -0.1 (Section V), both modes
  contact_hysteresis:              # when a contact step retracts by eta_3 (Section IV-D)
    enabled: true
    release_mm: 0.1
    dwell_steps: null              # null: 30 (model), 0 (images)
    relief: true
    regulate_penetration: true     # regulate the penetration the B-scan shows (in contact)
    penetration_setpoint_mm: null  # null: 0.05 (model), off (images): the arc reads ~0.09 on the rigid board
  normal_filter_gain: 0.01         # filter on the tissue normal m; 1: m as each step draws it
  lens_step_bound: true            # limit the lens' motion along the tissue per tracking step
  lens_step_bound_mm: null         # null: path.bscan_spacing_mm in images mode below path.spacing_mm, else none
  horizon_steps: 5.0               # N of eq. (20)
  visibility_rect_px: [40.0, 40.0, 600.0, 440.0]
  use_thresholds: true             # Algorithm 1; false = Fig. 6 (b)
  orientation_threshold: 0.1       # e_o,t
  image_threshold_px: 10.0         # e_i,t
  initial_positioning_steps: 30
  max_steps: 3000
  solver:
    eps_abs: 1.0e-5                # osqp only has to find the active set: the answer is
    eps_rel: 1.0e-5                # polished and KKT-checked (docs/controller.md)
    max_iter: 100
    check_termination: 10
    primal_tol: 1.0e-7
    dual_tol: 1.0e-9
    x_correction_tol: 1.0e-6       # largest refinement correction of a polished answer
    active_slack: 1.0e-3
oct:
  perception_depth_mm: 3.0
scene:
  normal: [-0.5, 0.0, -0.866025]   # m of Section V, in F_c0
  tissue_depth_mm: 90.0
path:
  kind: circle
  radius_mm: 30.0
  spacing_mm: 1.0
  bscan_spacing_mm: 0.1
  image_points: []
sim:
  seed: 0
  normal_noise_cone_deg: 0.0
  image_noise_px: 0.0
  # Model errors of the true robot (true - model); null = the mode's default: none with
  # perception.mode model, the twin's (docs/perception.md) with perception.mode images.
  backlash_bending_tendon_mm: null
  backlash_endoscope_tendon_mm: null
  jc_scale_error: null
  jc_rotation_error_deg: null
  tissue: rigid                    # rigid | penetrable | compliant
  transport: inprocess             # inprocess | bridge (drive a bridge-sim process over zenoh)
  bridge_process: spawn            # spawn a bridge-sim on a free port | connect to bridge.endpoint
  bending_length_error_mm: null
  probe_length_error_mm: null
  focal_error_ratio: null
  principal_point_error_px: null
twin:                              # octscan bridge-sim
  time_mode: realtime              # realtime | lockstep
  camera_rate_hz: 30.0
  oct_rate_hz: 50.0
  joint_rate_hz: 500.0
  state_rate_hz: 100.0
  control_period_s: 0.02           # simulated time per controller step in lock-step
  joint_speed_max: [10.0, 12.0, 120.0, 10.0, 10.0]   # x: rad/s, mm/s, mm/s, mm/s, mm/s
  watchdog_s: 0.1
  command_latch_s: 0.3             # commanded and no command this long: latched fault until acknowledged
  frame_encoding: jpeg             # jpeg | png | bgr8
  jpeg_quality: 90
  bscan_encoding: mono8            # mono8 | png
  render:
    glints: false
    noise_sigma_dn: 0.0
    occluded_marker: -1
    occluded_fraction: 0.0
    hide_marker: -1                # marker covered in frames hide_from_frame .. + hide_frames - 1
    hide_from_frame: 0
    hide_frames: 0
bridge:
  robot_id: twin
  endpoint: tls/127.0.0.1:7447     # the bridge listens, the backend connects; tls/: mutual TLS
  zenoh_config: ""                 # or a zenoh JSON5 file: configs/zenoh/*.json5
  tls_dir: ""                      # certificates; "": ~/.config/octscan/tls, made on first use
  heartbeat_period_s: 0.02
  heartbeat_timeout_s: 0.1
  connect_timeout_s: 10.0
controller:                        # octscan controller: the real-time process
  endpoint: tls/127.0.0.1:7448     # it listens, the web process connects (and to the bridge)
  key_file: null                   # the web process's signing secret; null: ~/.config/octscan/controller.key
  query_timeout_s: 2.0             # the web process waits this long for an answer
  state_period_s: 0.1              # the controller's state published this often (and on change)
  lease_silent_after_s: 1.0        # no lease word from the web process this long: a scan pauses
  request_max_age_s: 30.0          # a signed request older than this is refused
perception:
  mode: model                      # model (ground truth, Section V) | images (Section VI)
  markers:
    hsv_ranges: [[[40, 110, 40], [85, 255, 255]], [[90, 110, 40], [130, 255, 255]]]
    offsets_from_lens_mm: [0.0, 25.0]
    min_pixels: 6
    search_radius_px: 40.0
    detection_sigma_px: 1.0
    process_sigma_px: 2.0
    gate_sigmas: 6.0
  registration:
    iterations: 3
    damping_px2: 1.0e-2
    prior_sigma: [0.05, 0.05, 1.0]   # encoders' prior [rad, rad, mm]; null: images alone
    lost_prior_scale: 0.2          # the prior's sigmas times this while a marker is lost
  board:                           # the ChArUco board on the tissue
    squares_x: 9
    squares_y: 7
    square_mm: 10.0
    marker_mm: 7.5
    dictionary: DICT_4X4_50
  board_worker: false              # true: the board on its own thread (off the control path)
  oct:                             # contact detection (Section VI-B)
    marker_thickness_mm: 0.08      # h_m; h_s comes from the B-scan layout
    threshold: 120                 # grey level of a white pixel
    background_margin: 40          # ... and above its row's lower quartile by this (ghosts)
    min_neighbours: 3              # fewer white neighbours of 8: noise
    min_group_px: 20               # smaller connected groups: dropped
    streak_fraction: 0.6           # A-lines white over more of the kept rows: streaks
    surface_rise_grey: 20.0        # profile rise that tells a surface seen from one touching
    contact_tolerance_px: 0.5      # CONTACT when h_i is this close to the first kept row
service:                           # octscan serve
  host: 127.0.0.1                  # loopback unless asked otherwise
  port: 8000
  viser_port: 8081                 # the 3D view (0: none)
  recordings_dir: out/scans        # one folder per scan: scan.mcap, metrics, timeline, report
  sensor_timeout_s: 0.2            # no B-scan this long during a scan: fault, hold
  markers_lost_hold_frames: 5      # images mode: a marker lost longer holds until resumed (0: never)
  bridge_lost_after_s: 0.25        # no bridge heartbeat this long: bridge lost, scan fault (latched); the bridge itself holds at 0.1 s
  path_check_budget_s: 1.5         # a path check decides what it can in this long (a worker); the rest: "not checked"
  report_timeout_s: 120.0          # a scan report rendered in a worker past this long is given up
  reconfigure_plan_budget_s: 5.0   # a live lift-and-reconfigure search (worker; robot held) past this is given up
  camera_stale_frames: 3           # images mode: no frame for this many periods holds the robot (0: never)
  penetration_limit_mm: 0.35       # contact arc says the sheath is pressed in deeper: retract, hold
  retract_mm: 1.0                  # how far a retraction moves the lens off the tissue
  console_dir: null                # the built console served at / (null: frontend/dist)
  max_body_bytes: 4000000          # larger request bodies: 413
  max_ws_message_bytes: 65536      # larger WebSocket messages from a client: closed (1009)
  auth:
    enabled: true                  # tokens with roles viewer / operator / admin
    tokens_file: null              # null: ~/.config/octscan/tokens.json (sha256 of each token)
    allowed_origins: []            # browsers' WebSocket origins; []: the service's own URL
    enable_timeout_s: 0.5          # the console's enable signal missing this long: pause
    page_stall_s: 2.0              # a console page frozen this long stops its enable signal
