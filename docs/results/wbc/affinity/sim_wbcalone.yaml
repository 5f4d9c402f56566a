name: sim
robot: go2
network:
  multicast_scouting: false
  router:
    host: local
    listen:
    - tcp/127.0.0.1:7447
  hosts:
    local:
      mode: peer
      connect:
      - tcp/127.0.0.1:7447
      listen:
      - tcp/127.0.0.1:0
netem: []
services:
  sim:
    host: local
    run: umi_sim.service:SimService
    restart: on-failure
    params:
      backend: mujoco
      control_latency_s: 0.02
      command_timeout_s: 0.25
      camera_rate_hz: 15
    sched:
      cpus:
      - 0
  odom:
    host: local
    run: umi_odom.service:OdomService
    restart: on-failure
    params:
      source: sim
      sim:
        latency_s: 0.01
    sched:
      cpus:
      - 0
  wbc:
    host: local
    run: umi_wbc.service:WbcService
    restart: on-failure
    params:
      controller: default
      smoothing_s: 0.1
      stand_up_s: 2.0
    sched:
      cpus:
      - 1
  policy:
    host: local
    run: umi_policy.replay:ReplayPolicy
    restart: 'no'
    params:
      generate:
        kind: toss
        seed: 0
        duration_s: 20
      rate_hz: 10
      horizon_s: 1.0
      start_after_s: 3.0
    sched:
      cpus:
      - 0
  recorder:
    host: local
    run: umi_core.record:RecorderService
    restart: on-failure
    params:
      output: .umi/recordings/sim-{time}.mcap
      streams:
      - joints/state
      - joints/command
      - odom/pose
      - ee/state
      - ee/trajectory
      - camera/wrist
      - sim/truth
      - sim/clock
      - svc/status
    sched:
      cpus:
      - 0
