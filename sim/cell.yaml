# Geometry and behaviour of the simulated ETFA workcell: ONE file for all of it.
#
# Units: metres, seconds, radians. World frame: the floor is z = 0; x runs along the table and the
# robot's linear axis (human-only area at small x, shared area in the middle, robot-only area
# beside and behind it); y runs across the table from the human side (y < 0) to the robot side
# (y > 0).
#
# Layout seen from above (not to scale):
#
#   y ^      rail + carriage (linear axis, 2.4 m travel) ===============================================
#     |  +-----------------------------------------------------------------------------------------------+
#     |  |                                                                               [orange x6]     |
#     |  |  [white x6]                         [blue x6][robot release x12]                              |
#     |  |  [human release x12]                 shared   (the mosaic)                                   |
#     |  +-----------------------------------------------------------------------------------------------+
#     |        (human stands here, facing +y, steps along x)
#     +--------------------------------------------------------------------------> x
#
# Why this layout (issue #7: the structure of the authors' 'safety areas' cell): the robot's release
# area (the mosaic it builds) lies right beside the blue cubes of the shared area, while its orange
# stock sits at the far end of a 2.4 m linear axis, ~1.6 m from the shared area. So which tasks
# overlap matters: a human picking or placing blue stops or slows the robot while it works at the
# mosaic or in the shared area (place_orange, its blue tasks, the start of pick_orange) but hardly
# while it fetches orange cubes at the far end (as in the authors' data: pick_orange with the
# human's pick_blue 1.03, place_orange with it 2.34). The white cubes and the human's release area
# lie more than the orange distance from anywhere the robot works, so white tasks never slow it.
# The orange cubes are far out of the human's reach.
#
# Slot grids: `origin` is the centre of the first slot (x, y); slots fill `cols` along +x with
# pitch[0] and `rows` along +y with pitch[1]. Slots are numbered row by row from 1.

sim:
  time_step: 0.01          # simulated seconds per step
  task_timeout: 120.0      # a task still running this long (sim s) ends with outcome 0
  visual_meshes: true      # false: draw the UR5e with its light collision meshes (faster load/render)

table:
  center: [1.9, 0.0]       # x, y of the table top centre
  size: [3.8, 0.8]         # length (x), depth (y): long enough for the far orange stock
  height: 0.75             # z of the top surface
  thickness: 0.04

cube_size: 0.05            # edge of every cube

cubes:                     # six per colour, resting on the table
  white:                   # reachable by the human only
    origin: [0.22, -0.12]
    rows: 2
    cols: 3
    pitch: [0.12, 0.12]
  blue:                    # shared area, reachable by both; > 1.0 m (the orange distance) from the white work
    origin: [1.65, -0.10]
    rows: 2
    cols: 3
    pitch: [0.12, 0.12]
  orange:                  # reachable by the robot only: the far end of the axis, ~1.6 m from the shared area
    origin: [3.30, 0.12]
    rows: 2
    cols: 3
    pitch: [0.12, 0.12]

release_areas:             # one per agent; a place task uses the free slot nearest to the hand/TCP
  ur5_on_guide:             # the robot's mosaic, right beside the blue cubes (12 slots, 4 x 3)
    origin: [1.97, 0.0]
    rows: 3
    cols: 4
    pitch: [0.08, 0.08]
  human_right_arm:
    origin: [0.08, -0.34]
    rows: 2
    cols: 6
    pitch: [0.07, 0.075]

shared_area:               # drawn on the table only (the safety zones come from distances)
  center: [1.54, -0.04]
  size: [0.46, 0.34]

robot:
  name: ur5_on_guide
  rail:
    origin: [1.1, 0.60, 0.0]   # world position of the rail's start (x), its line (y), the floor (z)
    length: 2.7                # a 2.4 m-stroke linear axis (common for gantry/track-mounted cobots)
    travel: 2.4                # prismatic joint range [0, travel]; carriage x = origin.x + (length - travel)/2 + q
    height: 0.72               # rail top
    carriage: [0.3, 0.3, 0.05] # carriage box; the UR5e base sits on top of it
  gripper_length: 0.15         # tool flange to TCP (finger tips)
  gripper_width: 0.08          # square section of the gripper's collision box (what the safety monitor sees)
  finger_length: 0.05
  # Home: axis position, then the six UR5e joints (pan, lift, elbow, wrist 1-3); tool pointing down.
  home: [0.85, -1.5708, -1.7, 1.9, -1.7708, -1.5708, 0.0]
  speed:                       # nominal (100 %) limits used to time-parametrise the joint trajectories
    joint_velocity: 0.9        # rad/s, every arm joint
    joint_acceleration: 1.6    # rad/s^2
    axis_velocity: 1.0         # m/s
    axis_acceleration: 1.5     # m/s^2
    tcp_velocity: 0.15         # m/s, cap for the vertical approach/retreat near a cube
    min_segment_time: 0.3      # s
  approach_height: 0.12        # pre-grasp / pre-release pose above the target
  grasp_offset: 0.01           # TCP above a cube's centre when grasping it; a held cube hangs this far below the TCP
  grasp_time: 0.5              # gripper closing
  release_time: 0.4            # gripper opening
  planning_time:               # motion planning before the robot moves (log-normal, seeded)
    mean: 0.25
    std: 0.06
  failure_probability: 0.0     # chance that a grasp fails (outcome 0, cube stays)

human:
  name: human_right_arm
  stand_y: -0.62               # y of the hip (the human faces +y)
  hip_height: 0.95
  home_x: 0.32                 # hip x at rest
  x_range: [0.0, 1.7]          # the human steps sideways within this range (to the blue cubes)
  max_lean: 0.6                # rad, forward lean of the torso when a target is far
  rest_hand: [0.42, -0.47, 0.95]  # hand position at rest, relative to the world, with the hip at home_x
  torso: {radius: 0.16, length: 0.34}   # capsule from the hip up; length = straight part
  head_radius: 0.10
  neck: 0.70                   # hip to head centre
  shoulder: [0.19, 0.0, 0.45]  # right shoulder relative to the hip (x = right, z = up)
  upper_arm: {length: 0.32, radius: 0.05}
  forearm: {length: 0.27, radius: 0.04}
  hand_radius: 0.045           # the hand sphere's centre is `hand_offset` beyond the forearm's end
  hand_offset: 0.07
  elbow_hint: [0.45, -0.2, -1.0]  # preferred elbow direction (outward right, back, down)
  step_x_offset: 0.28          # when stepping, hip x = target x - this
  step_speed: 0.8              # m/s, mean sideways stepping speed (caps the move time from below)
  # Timing, all log-normal with the given mean and std (seeded):
  reaction_time: {mean: 1.2, std: 0.3}    # from the task start to the first motion
  grasp_time: {mean: 2.0, std: 0.45}
  release_time: {mean: 1.2, std: 0.3}
  # Movement time from Fitts' law, MT = a + b log2(1 + D / W), times a log-normal speed factor
  # with mean 1 and std `speed_cv`; the hand follows a minimum-jerk profile over MT.
  fitts: {a: 0.35, b: 0.32, width: 0.05}
  speed_cv: 0.12
  lift: 0.08                   # peak height of the hand's arc above the straight line
  # A pick ends with the cube in hand, lifted this much straight up from where it was grasped
  # (the following place starts there); a place ends with the hand withdrawn to rest.
  pick_lift: 0.06
  # Human caution: speed factor of the human's movements while the zone is red/orange (1.0 = the
  # human ignores the robot). People measurably slow down and hesitate when their hand is close
  # to a robot arm; in the red zone the hand is within 0.5 m of an arm that has just stopped and
  # may restart, so the human creeps (15 % of the free speed), in the orange zone it moves at half.
  caution: {red: 0.15, orange: 0.5}
  failure_probability: 0.0

safety:                        # ISO/TS 15066 speed and separation monitoring (at least as strict as the
                               # authors' 'safety areas' scenario: the red area stops the robot)
  red_distance: 0.5            # min human-robot distance below this: protective stop (scale 0)
  # Below this: reduced speed. ISO 13855 / TS 15066 protective separation: a 1.6 m/s hand over
  # ~0.5 s of sensing + stopping is 0.8 m, plus robot travel and intrusion allowance: 1.0 m.
  orange_distance: 1.0
  orange_scale: 0.25           # fraction of nominal speed in the orange zone (~250 mm/s TCP, a usual
                               # collaborative reduced speed)
  # A protective stop restarts automatically only this long after the separation is restored
  # (a restart hysteresis, so the robot does not jerk on and off at the zone border).
  resume_delay: 2.0
  report_distance: 5.0         # min_distance() and state() report the distance up to this (farther: this value)

render:                        # default camera of render_png (TinyRenderer, CPU only)
  camera_target: [1.85, 0.0, 0.8]
  camera_distance: 4.1
  camera_yaw: 35.0             # degrees; 0 looks from the human's side along +y
  camera_pitch: -45.0
  fov: 50.0
  clip: [0.05, 20.0]           # near and far clipping planes, m
  light_direction: [0.6, -1.0, 2.0]
  shadows: true
  overlay:                     # the text panel of render_png(annotate=True); colours RGB(A) 0-255, sizes in pixels
    zone_colors: {green: [20, 140, 40], orange: [225, 115, 0], red: [210, 20, 20]}   # the time/zone line
    text_color: [25, 25, 25]   # one line per agent
    legend_color: [90, 90, 90] # the zone thresholds
    background: [255, 255, 255, 200]
    font_size: [10, 22]        # min, max; in between: image height / lines_per_height
    lines_per_height: 38
    padding: 6
    line_gap: 5

appearance:                    # drawn only: colours (RGBA 0-1) and shapes no distance query sees
  floor: {size: [5.0, 3.2], thickness: 0.01, color: [0.82, 0.82, 0.8, 1.0]}   # top at z = 0, centred under the table
  table_color: [0.72, 0.6, 0.45, 1.0]
  table_legs: {width: 0.06, inset: 0.06, color: [0.4, 0.4, 0.42, 1.0]}       # inset: leg centre from the top's edges
  paint:                       # the shared and release areas painted on the table top
    thickness: 0.002
    shared_lift: 0.001         # paint centre above the table top; the release areas a little higher,
    release_lift: 0.0015       # so they stay visible where they overlap the shared area
    release_margin: 0.045      # beyond the outer slot centres
  area_colors:
    shared: [0.62, 0.74, 0.95, 1.0]
    robot: [0.62, 0.85, 0.62, 1.0]    # the robot's release area
    human: [0.95, 0.9, 0.55, 1.0]     # the human's
    other: [0.8, 0.8, 0.8, 1.0]       # any further release area
  cube_colors:
    white: [0.96, 0.96, 0.96, 1.0]
    orange: [1.0, 0.48, 0.05, 1.0]
    blue: [0.12, 0.32, 0.92, 1.0]
  robot:
    link_color: [0.62, 0.72, 0.8, 1.0]   # UR's mtl colours are very dark: these links get the familiar UR blue-grey
    lightened_links: [upper_arm_link, forearm_link]
    rail_color: [0.35, 0.35, 0.38, 1.0]
    carriage_color: [0.55, 0.56, 0.6, 1.0]
    gripper_color: [0.12, 0.12, 0.12, 1.0]
    rail_beam: [0.24, 0.12]           # width, height of the rail beam; its top at robot.rail.height
    rail_posts: 0.08                  # square section of the two posts under the rail, centred this far in from its ends
    gripper_radius: 0.04              # the gripper's body, a cylinder
    finger_size: [0.02, 0.012]        # x, y section of each finger
    finger_offset: 0.03               # finger centres from the gripper axis (y)
  human:
    skin: [0.93, 0.76, 0.62, 1.0]     # head, forearm, hand
    shirt: [0.16, 0.5, 0.36, 1.0]     # torso, upper arms
    jeans: [0.2, 0.25, 0.45, 1.0]
    torso_box: [1.1, 0.7, 0.8]        # the torso is drawn as a box: half extents in torso radii (z: beyond half its length)
    leg_radius: 0.07
    leg_gap: 0.06                     # a leg ends this far below the hip and above the floor
    leg_spread: 0.09                  # leg axis from the hip centre, sideways
    left_arm: {length: 0.5, radius: 0.045}   # hangs still
    left_arm_offset: [-0.03, 0.0, -0.27]     # its centre from the left shoulder
