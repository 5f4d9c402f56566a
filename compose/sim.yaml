# Everything on one machine, in simulation. `umi up compose/sim.yaml` (or `make demo`).
#
# The robot interface in simulation (sim), its odometry (odom), the whole-body controller (wbc) tracking what the
# trajectory-replay policy (policy: the paper's "oracle") sends, and the recorder. `umi demo compose/sim.yaml`
# runs one episode: the policy plays a 20 s toss from where the TCP stands, then everything is taken down.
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
  sim:                          # the robot interface: joints/state, sim/truth, camera/wrist <- joints/command
    host: local
    run: umi_sim.service:SimService
    restart: on-failure
    sched: {realtime_priority: 49}  # see wbc
    params:
      backend: mujoco           # one robot on the CPU in real time; "warp" = MuJoCo Warp (many robots, GPU)
      control_latency_s: 0.02   # as in training
      command_timeout_s: 0.25   # then damping
      settle_s: 15              # the PD stand run first: the robot stands settled from t = 0 (docs/sim.md)
      camera_rate_hz: 15
  odom:                         # the task frame: sim truth as a pose estimate -> odom/pose
    host: local
    run: umi_odom.service:OdomService
    restart: on-failure
    sched: {realtime_priority: 48}  # see wbc
    params:
      source: sim
      sim: {latency_s: 0.01}    # the pose latency the WBC is trained with; 0.14 imitates the iPhone
  wbc:                          # 50 Hz whole-body control: joints/state + odom/pose + ee/trajectory -> joints/command
    host: local
    run: umi_wbc.service:WbcService
    restart: on-failure
    # The control loop and what feeds it (sim, odom) preempt everything else: on a loaded machine (a policy
    # sampling on the CPU, a busy CI host) time-sharing let them starve: stale joint states, a 0.25 s gap in
    # commands, a fall. Needs root or CAP_SYS_NICE; without it they run time-shared and say so.
    sched: {realtime_priority: 50}
    params:
      controller: default       # the committed controller (services/wbc/controllers/default)
      smoothing_s: 0.1          # a new chunk is blended in over this time
      stand_up_s: 2.0
  policy:                       # the oracle: a generated toss, chunks of 1 s at 10 Hz, as a learned policy sends
    host: local
    run: umi_policy.replay:ReplayPolicy
    restart: "no"               # a restarted replay would start the trajectory again
    params:
      generate: {kind: toss, seed: 0, duration_s: 20}
      rate_hz: 10
      horizon_s: 1.0
      start_after_s: 3.0        # after the first ee/state: the WBC stands up (stand_up_s) before it tracks
  recorder:
    host: local
    run: umi_core.record:RecorderService
    restart: on-failure
    params:
      output: .umi/recordings/sim-{time}.mcap
      streams: [joints/state, joints/command, odom/pose, ee/state, ee/trajectory, camera/wrist, sim/truth, sim/clock, svc/status]
