# Five AgileX Limos on rosbridge_server, poses from vrpn_client_ros (NOKOV, OptiTrack, Vicon...).
# Use it with `sgf deploy --config limo5 ...` or copy it and edit the topics, the arena and the limits.
#
# Frames: the mocap (world) frame, metres; the arena is the square |x|, |y| <= half around `center`,
# rotated by `rotation` (rad); the task's arena (100 units wide) maps onto it, `scale` task units per
# metre (0: task half-width 50 / half). At scale 25 the task's top speed, 10 units/s, is 0.4 m/s.
center: [0.0, 0.0]
half: 2.0
rotation: 0.0
scale: 0.0
offset: 0.1            # m: differential-drive robots are steered by the point this far ahead of the axle centre
rate: 20.0             # Hz: Twist messages per robot per second (the Limo driver has no timeout: we never pause)
velocity_filter: 0.1   # s: low-pass time constant of the differenced mocap positions
estop_topic: /sgf/estop  # std_msgs/Bool; true stops every robot and ends the run
cmd_timeout: 0.0        # s: each base's command timeout (cmd_vel watchdog), the only stop when sgf is killed or
                        # loses the socket for good. limo_base has none: run e.g. twist_mux (with a topic timeout)
                        # between sgf and each base, and put its timeout here; 0 makes deploy warn.
frame_id: world
limits:
  max_speed: 0.5       # m/s of the control point
  max_linear: 0.6      # m/s |linear.x| (and |linear.y| for mecanum)
  max_angular: 2.5     # rad/s |angular.z|
  margin: 0.25         # m: the geofence lies this far inside the arena edge
  brake_time: 0.5      # s: barriers let a robot approach at distance / brake_time
  min_separation: 0.4  # m between robot centres
  pose_timeout: 0.3    # s without a new pose stamp: that robot is stopped
  abort_after: 2.0     # s a robot may stay stopped by a fault before the run is aborted
  max_jump_speed: 3.0  # m/s implied by consecutive poses above which a pose is rejected as a glitch
  max_yaw_rate: 5.0    # rad/s likewise (catches a yaw flipped by pi)
robots:
  - {name: limo1, cmd_topic: /limo1/cmd_vel, pose_topic: /vrpn_client_node/limo1/pose, drive: differential, role: agent}
  - {name: limo2, cmd_topic: /limo2/cmd_vel, pose_topic: /vrpn_client_node/limo2/pose, drive: differential, role: agent}
  - {name: limo3, cmd_topic: /limo3/cmd_vel, pose_topic: /vrpn_client_node/limo3/pose, drive: differential, role: agent}
  - {name: limo4, cmd_topic: /limo4/cmd_vel, pose_topic: /vrpn_client_node/limo4/pose, drive: differential, role: agent}
  - {name: limo5, cmd_topic: /limo5/cmd_vel, pose_topic: /vrpn_client_node/limo5/pose, drive: differential, role: agent}
# For pursuit (4 pursuers + 1 prey) set limo5's role to evader: its pose is read, it is never commanded.
