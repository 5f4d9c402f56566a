# Everything on one machine, in simulation. `umi up compose/sim.yaml` (or `make demo`).
#
# Later issues add here: sim (MuJoCo robot interface), odom, wbc and a policy. Today: the embedded router and
# the recorder, which already shows the bus, liveliness, status and recording working end to end.
name: sim
robot: go2

network:
  multicast_scouting: false
  router:                       # an embedded Zenoh router (a Python session in router mode) run by the launcher
    host: local
    listen: [tcp/127.0.0.1:7447]
  hosts:
    local:
      mode: peer                # peers talk directly once the router has introduced them (gossip)
      connect: [tcp/127.0.0.1:7447]
      listen: [tcp/127.0.0.1:0]

# Latency injection per key expression, applied where the samples are published; e.g. the paper's 20 ms
# control latency:
#   - {key: umi/*/joints/command, delay_ms: 20}
netem: []

services:
  recorder:
    host: local
    run: umi_core.record:RecorderService
    restart: on-failure
    params:
      output: .umi/recordings/sim-{time}.mcap
      streams: [joints/state, joints/command, odom/pose, ee/state, ee/trajectory, sim/truth, svc/status]
