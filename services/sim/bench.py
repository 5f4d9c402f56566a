"""``umi bench sim``: how fast the simulator runs, measured side by side in one run.

- CPU real-time factor, camera off and on: the simulator service's own work (physics, PD, building and publishing
  joints/state, sim/truth and sim/clock at 200 Hz, and with the camera: rendering + JPEG + publishing at 20 Hz),
  run flat out in lockstep mode, where every camera frame asked for is rendered before the physics goes on. The
  service renders in its own thread in real time, so this is a lower bound of what it sustains.
- MuJoCo Warp physics steps per second (PD kernel included) at each requested number of worlds.
"""

from __future__ import annotations

import time

from umi_sim.backend import make_backend
from umi_sim.model import RobotModel


def service_realtime_factor(sim_seconds: float, camera_rate_hz: float) -> dict[str, float]:
    # Imported here: the Warp measurement alone needs only the simulator stack (the GPU machine's bundle).
    from umi_core.bench import free_port
    from umi_core.bus import Bus, zenoh_config
    from umi_sim.service import SimConfig, SimService

    bus = Bus(zenoh_config(mode="peer", listen=[f"tcp/127.0.0.1:{free_port()}"]), robot="bench", source="bench")
    cfg = SimConfig(backend="mujoco", lockstep=True, camera_rate_hz=camera_rate_hz)
    svc = SimService("bench-sim", cfg, bus)
    try:
        svc.setup()
        svc.advance(round(0.5 / svc.backend.dt_s))  # warm-up (first renders are slow)
        t0 = time.perf_counter()
        svc.advance(round(sim_seconds / svc.backend.dt_s))
        wall_s = time.perf_counter() - t0
        out = {"realtime_factor": sim_seconds / wall_s, "wall_s": wall_s}
        if svc.camera is not None:
            out["camera_render_ms"] = svc.camera.render_ms
        return out
    finally:
        svc.teardown()
        bus.close()


def warp_steps_per_s(n_worlds: int, device: str | None, seconds: float = 3.0) -> dict[str, float]:
    sim = make_backend("warp", RobotModel(), n_robots=n_worlds, device=device)
    sim.step(8)  # compiles kernels / captures the CUDA graph
    sim.host_arrays()  # synchronises
    n, wall_s = 8, 0.0
    while True:
        t0 = time.perf_counter()
        sim.step(n)
        sim.host_arrays()
        wall_s = time.perf_counter() - t0
        if wall_s > seconds / 4 or n >= 4096:
            break
        n *= 4
    # As the service steps: one call per physics step (it publishes every step), the same number of steps.
    t0 = time.perf_counter()
    for _ in range(n):
        sim.step(1)
    sim.host_arrays()
    one_by_one_s = time.perf_counter() - t0
    return {"worlds": n_worlds, "device": str(sim.device), "steps": n, "wall_s": wall_s,
            "physics_steps_per_s": n_worlds * n / wall_s, "step_ms": wall_s / n * 1e3,
            "one_by_one_step_ms": one_by_one_s / n * 1e3}


def run_sim_bench(sim_seconds: float = 5.0, warp_worlds: list[int] | None = None, device: str | None = None,
                  cpu_rtf: bool = True) -> dict:
    result: dict = {}
    if cpu_rtf:
        off = service_realtime_factor(sim_seconds, camera_rate_hz=0.0)
        on = service_realtime_factor(sim_seconds, camera_rate_hz=20.0)
        result["cpu_realtime_factor_camera_off"] = off["realtime_factor"]
        result["cpu_realtime_factor_camera_on"] = on["realtime_factor"]
        result["camera_on_over_off"] = on["realtime_factor"] / off["realtime_factor"]
        result["camera_render_ms"] = on["camera_render_ms"]
    for n in warp_worlds or []:
        r = warp_steps_per_s(n, device)
        result[f"warp_{n}_worlds_steps_per_s"] = r["physics_steps_per_s"]
        result[f"warp_{n}_worlds_step_ms"] = r["step_ms"]
        result[f"warp_{n}_worlds_one_by_one_step_ms"] = r["one_by_one_step_ms"]
        result["warp_device"] = r["device"]
    worlds = sorted(warp_worlds or [])
    if len(worlds) >= 2:
        lo, hi = worlds[0], worlds[-1]
        result[f"warp_{hi}_over_{lo}_worlds"] = (result[f"warp_{hi}_worlds_steps_per_s"]
                                                 / result[f"warp_{lo}_worlds_steps_per_s"])
    return result


if __name__ == "__main__":
    # The same measurement without the CLI's dependencies, for machines that have only the simulator stack
    # (the GPU machine's offline bundle): python -m umi_sim.bench --warp-worlds 1,64,4096 --device cuda:0
    import argparse
    import json

    parser = argparse.ArgumentParser(prog="python -m umi_sim.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--warp-worlds", default="1,64")
    parser.add_argument("--device", default=None)
    parser.add_argument("--no-cpu-rtf", dest="cpu_rtf", action="store_false")
    args = parser.parse_args()
    worlds = [int(w) for w in args.warp_worlds.split(",") if w.strip()]
    print(json.dumps(run_sim_bench(args.seconds, worlds, device=args.device, cpu_rtf=args.cpu_rtf)))
