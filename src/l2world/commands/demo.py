"""``l2world demo [cartpole|maze]``: the paper's experiments end to end on the CPU
(``l2world.demo``, ``l2world.demo_maze``)."""

from __future__ import annotations


def run(a) -> None:
    if a.family == "maze" and a.dry_run:
        from l2world.plan_resources import dry_run
        dry_run(a.out or "demo-maze", a.plan, 1.0 if a.scale is None else a.scale, a.set,
                a.seed, a.workers, a.threads, a.with_baselines, json_path=a.json)
        return
    if a.family == "maze":
        from l2world.demo_maze import demo_maze
        demo_maze(a.out or "demo-maze", a.plan, 1.0 if a.scale is None else a.scale, a.set,
                  a.seed, a.workers, a.threads, a.with_baselines, progress=not a.no_progress)
        return
    from l2world.demo import demo
    demo(a.out or "demo-out", 1 / 16 if a.scale is None else a.scale, a.eval_scale,
         [p for i in (a.preset or ["cartpole", "cpu"]) for p in i.split(",")], a.set,
         a.seed, a.workers, progress=not a.no_progress, diagnostics=not a.no_diagnostics)


def add_parser(sub) -> None:
    d = sub.add_parser("demo", help="the ICL demos end to end on the CPU: cart-pole (default) "
                       "or maze")
    d.add_argument("family", nargs="?", default="cartpole", choices=["cartpole", "maze"])
    d.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (default: demo-out, or demo-maze for the maze demo)")
    d.add_argument("--scale", type=float, default=None,
                   help="training-set scale (cart-pole: 1/16 of the paper's sets; maze: 1 = "
                   "the plan's frames and steps)")
    d.add_argument("--eval-scale", type=float, default=0.5, help="cart-pole: evaluation-set scale")
    d.add_argument("--preset", nargs="+", default=None,
                   help="cart-pole: model presets (default: cartpole cpu)")
    d.add_argument("--plan", default="cpu", choices=["cpu", "paper", "tiny", "tiny-frames"],
                   help="maze: cpu (the top-down rung as raw cells, this machine), paper "
                   "(first-person, GPU), tiny / tiny-frames (smoke runs)")
    d.add_argument("--threads", type=int, default=1, help="maze: torch threads per stage")
    d.add_argument("--dry-run", action="store_true",
                   help="maze: print the resource plan (frames, disk, RAM, GPU memory, time per "
                   "stage, each figure's source) and check the disk; runs nothing")
    d.add_argument("--json", metavar="PATH", help="maze, --dry-run: also write the plan as JSON")
    d.add_argument("--no-diagnostics", action="store_true",
                   help="cart-pole: skip the diagnostics stage (checkpoints, shuffle, horizon, "
                   "predictive coding, memory map of the 4-envs and 8k models)")
    d.add_argument("--with-baselines", action="store_true",
                   help="maze: also train and evaluate the dreamer and nwm baselines")
    d.add_argument("--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--workers", type=int, default=2,
                   help="processes: data generation, and maze: models trained side by side")
    d.add_argument("--no-progress", action="store_true", help="no progress bars")
    d.set_defaults(func=run)
