"""What one episode of `umi wbc eval` touches in the steps before it stops surviving.

    .venv/bin/python tools/fall_contacts.py CONTROLLER TRAJECTORIES --episodes 500 --seed 2 --episode 474 \
        --at-s 2.24 [--steps-before 6]

Reruns `umi wbc eval`'s own loop (umi_wbc.train.eval.evaluate with an on_step look: the same draws for the
same episodes and seed) and, for the ``steps_before`` control steps up to (not including) the one at ``at_s``
(an entry of its ``fallen_episodes``), prints that episode's geom contacts (both bodies, penetration), the
contact forces of the bodies survival counts or allows, and the base pose (position, quaternion w x y z). It
stops there. The step that ends the episode is not shown: the env resets an ended episode within that same
step, so its state is already the next episode's (docs/wbc.md, "From scratch in fifteen minutes").
"""

from __future__ import annotations

import argparse

import umi_wbc.train.eval as evaluation


class _Stop(Exception):
    pass


def _print_world(env, w: int, step: int) -> None:
    mjm = env.model.mj
    n = int(env.d.nacon.numpy()[0])
    geoms, worlds = env.d.contact.geom.numpy()[:n], env.d.contact.worldid.numpy()[:n]
    dists = env.d.contact.dist.numpy()[:n]
    print(f"step {step} ({step * env.dt:.2f} s): base pos {env.qpos[w, :3].numpy().round(3)} m, "
          f"quat {env.qpos[w, 3:7].numpy().round(3)}")
    for (g1, g2), dist in zip(geoms[worlds == w], dists[worlds == w], strict=True):
        b1, b2 = mjm.body(mjm.geom_bodyid[g1]).name, mjm.body(mjm.geom_bodyid[g2]).name
        print(f"  {mjm.geom(g1).name or g1} ({b1}) - {mjm.geom(g2).name or g2} ({b2}): {dist * 1000:.1f} mm")
    forces = {b: round(float(f), 1) for b, f in zip(env.model.contact_bodies, env.step_contact_force_n[w].tolist(),
                                                    strict=True) if f > 1.0}
    print(f"  contact forces N: {forces}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("controller")
    p.add_argument("trajectories")
    p.add_argument("--episodes", type=int, default=500, help="as the evaluation was run (its draws depend on it)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--episode", type=int, required=True, help="the fallen episode's index")
    p.add_argument("--at-s", type=float, required=True, help="its fallen_episodes at_s")
    p.add_argument("--steps-before", type=int, default=6)
    args = p.parse_args()
    world = args.episode

    def look(k: int, env) -> None:
        step = k + 1  # env steps done
        last = round(args.at_s / env.dt) - 1  # the step before the one at at_s
        if step >= last - args.steps_before + 1:
            _print_world(env, world, step)
        if step >= last:
            raise _Stop

    try:
        evaluation.evaluate(args.controller, args.trajectories, episodes=args.episodes, seed=args.seed,
                            on_step=look)
    except _Stop:
        return
    raise SystemExit(f"episode {args.episode} has no step at {args.at_s} s: give an at_s of its fallen_episodes")


if __name__ == "__main__":
    main()
