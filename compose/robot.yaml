# The robot side (Jetson on the Go2): whole-body controller, odometry and the hardware gateway, with the
# router that the GPU desktop (compose/desktop.yaml) connects to over the robot's network.
#
# Start on the robot:  umi up compose/robot.yaml --host robot
name: robot
robot: go2

network:
  multicast_scouting: false
  router:
    host: robot
    listen: [tcp/0.0.0.0:7447]  # reachable from the desktop (robot Wi-Fi / Ethernet)
  hosts:
    robot:
      mode: peer
      connect: [tcp/127.0.0.1:7447]
      listen: [tcp/127.0.0.1:0]

netem: []

# The robot services robot_gateway and wbc are added by their issues; the recorder keeps a log of every run.
services:
  odom:                         # the iPhoneVIO app on the robot's rear connects here over USB-C Ethernet
    host: robot
    run: umi_odom.service:OdomService
    restart: always
    params:
      source: iphone
      iphone: {port: 5555}      # the app's default; the phone's mount is configured in umi_odom.iphone
  recorder:
    host: robot
    run: umi_core.record:RecorderService
    restart: always
    params:
      output: /var/log/umi/robot-{time}.mcap
      streams: [joints/state, joints/command, odom/pose, ee/state, ee/trajectory, svc/status]
