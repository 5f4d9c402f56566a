# The GPU desktop: diffusion policy servers, connecting to the router on the robot (compose/robot.yaml).
#
# Start on the desktop:  umi up compose/desktop.yaml --host desktop
name: desktop
robot: go2

network:
  multicast_scouting: false
  hosts:
    desktop:
      mode: peer
      connect: [tcp/go2-jetson.local:7447]  # the robot's router; set to the robot's address on your network
      listen: [tcp/0.0.0.0:0]

netem: []

# The diffusion policy server (wrist camera + ee/state -> ee/trajectory; its rate and chunking come from the
# checkpoint's task settings); the recorder keeps what the desktop sees.
services:
  policy:
    host: desktop
    run: umi_policy.server:PolicyServer
    restart: on-failure
    params:
      checkpoint: runs/policy/latest.ckpt   # `umi policy train`'s, or a UMI checkpoint (`umi policy inspect` it)
      device: cuda:0                        # the CPU if CUDA is absent
      # The sampling loop as a CUDA graph over a TorchInductor-compiled copy, TF32 matmuls: 13.2 ms inference,
      # 43 ms observation -> trajectory at UMI's size on an H100, against 31 / 61 ms for the plain graph (the
      # server's default, which needs no compiler; docs/policy.md). Compiling adds ~30 s to the warm-up.
      optimize: cuda_graph_compiled
      tf32: true
  recorder:
    host: desktop
    run: umi_core.record:RecorderService
    restart: on-failure
    params:
      output: .umi/recordings/desktop-{time}.mcap
      streams: [camera/wrist, ee/state, ee/trajectory, policy/info]
