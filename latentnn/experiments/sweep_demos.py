"""Demo files for a sweep: one per task, collected with the scripted policy when missing.

Collection happens once, in the sweep's own process, before any run starts,
so workers never race to write the same file.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from latentnn.experiments.runner import RunSpec

#: demonstrations per task (paper: 5 / 10 / 10 / 20); pointmaze and fake are ours
PAPER_NUM_DEMOS = {"lift": 5, "door": 10, "stack": 10, "move_can": 20, "pointmaze": 10, "fake": 10}


def ensure_demos(
    task: str, path: Path, image_size: int, num_demos: int | None = None, seed: int = 0
) -> dict[str, Any]:
    """Collect ``path`` with the scripted policy if it is missing; return its counts.

    Returns ``{"num_demos", "total_steps", "collected"}``. An existing file is
    checked against ``image_size`` now, not in every worker.
    """
    from latentnn.demos.io import load_demos

    path = Path(path)
    collected = False
    if not path.exists():
        from latentnn.demos.collect import collect_demos
        from latentnn.demos.io import save_demos

        n = num_demos or PAPER_NUM_DEMOS.get(task, 10)
        episodes, stats = collect_demos(task, n, image_size=image_size, seed=seed)
        save_demos(
            path, episodes, task=task, image_size=image_size, camera_names=stats["camera_names"]
        )
        collected = True
    _, meta = load_demos(path, image_size=image_size, task=task)
    return {
        "num_demos": meta["num_demos"],
        "total_steps": meta["total_steps"],
        "collected": collected,
    }


def prepare_demos(
    specs: Sequence[RunSpec], num_demos: int | None = None, log: Callable[[str], None] = print
) -> None:
    """Make sure each task's demo file exists (collected once, here, not in the workers)
    and record its counts in the specs."""
    info: dict[str, dict[str, Any]] = {}
    for spec in specs:
        if spec.demos_path not in info:
            size = spec.make_config().env.image_size
            info[spec.demos_path] = ensure_demos(spec.task, Path(spec.demos_path), size, num_demos)
            d = info[spec.demos_path]
            verb = "collected" if d["collected"] else "using"
            log(
                f"sweep: {verb} {spec.demos_path}: {d['num_demos']} {spec.task} demos, "
                f"{d['total_steps']} steps"
            )
            if num_demos and d["num_demos"] != num_demos and not d["collected"]:
                log(f"sweep: note: --num-demos {num_demos} ignored, the file exists")
        d = info[spec.demos_path]
        spec.demo_info = {"num_demos": d["num_demos"], "demo_steps": d["total_steps"]}
