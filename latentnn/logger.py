"""Run logging: CSV files (train.csv, eval.csv), TensorBoard and a progress bar.

Keys are namespaced (``train/``, ``eval/``, ``explore/``, ``model/``, ``time/``);
each namespace ``ns`` goes to ``<run_dir>/<ns>.csv`` with a ``step`` column.
On resume, rows written after the checkpoint's step are dropped so curves have
no duplicated steps.
"""

from __future__ import annotations

import csv
from pathlib import Path

from tqdm import tqdm

# namespaces that share a CSV file with another (explore/ and model/ are logged
# at train time, so they sit in train.csv beside train/ and time/)
CSV_FILE = {"train": "train", "time": "train", "explore": "train", "model": "model", "eval": "eval"}


class Logger:
    def __init__(
        self, run_dir: Path, total_steps: int, tensorboard: bool = True, progress: bool = True
    ) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(str(self.run_dir / "tb"))
        self._bar = tqdm(
            total=total_steps,
            unit="step",
            dynamic_ncols=True,
            disable=not progress,
            mininterval=2.0,
        )
        self._postfix: dict[str, str] = {}
        self._headers: dict[Path, list[str]] = {}  # CSV headers, read once per file

    def truncate_after(self, step: int, also_at: tuple[str, ...] = ()) -> None:
        """Drop CSV rows with ``step`` greater than ``step`` (resume), and in the CSVs named
        in ``also_at`` (e.g. ``model``) the rows at ``step`` too: a latent-model phase that
        a checkpoint left unfinished writes its row again when it ends."""
        for path in self.run_dir.glob("*.csv"):
            with path.open(newline="") as f:
                rows = list(csv.DictReader(f))
            if not rows:
                continue
            last = step - 1 if path.stem in also_at else step
            kept = [r for r in rows if int(float(r["step"])) <= last]
            with path.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
                w.writeheader()
                w.writerows(kept)

    def log(self, metrics: dict[str, float], step: int) -> None:
        """Write ``metrics`` (namespaced keys) at env step ``step``."""
        by_file: dict[str, dict[str, float]] = {}
        for key, value in metrics.items():
            ns = key.split("/", 1)[0]
            by_file.setdefault(CSV_FILE.get(ns, ns), {})[key] = float(value)
            if self._writer is not None:
                self._writer.add_scalar(key, float(value), step)
        for name, row in by_file.items():
            self._append_csv(self.run_dir / f"{name}.csv", {"step": step, **row})

    def _append_csv(self, path: Path, row: dict[str, float]) -> None:
        header = self._headers.get(path)
        if header is None and path.exists():  # first write of this session (resume)
            with path.open(newline="") as f:
                header = next(csv.reader(f), [])
        if header is None:
            header = list(row)
            with path.open("w", newline="") as f:
                csv.writer(f).writerow(header)
        elif set(row) - set(header):  # a new key appeared: rewrite with a wider header
            with path.open(newline="") as f:
                old = list(csv.DictReader(f))
            header = header + [k for k in row if k not in header]
            with path.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=header)
                w.writeheader()
                w.writerows(old)
        self._headers[path] = header
        with path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=header).writerow(row)

    def progress(self, step: int, **postfix: str) -> None:
        self._postfix.update(postfix)
        self._bar.n = step
        self._bar.set_postfix(self._postfix, refresh=False)
        self._bar.refresh() if step == self._bar.total else self._bar.update(0)

    def sub_bar(self, total: int, desc: str, unit: str = "it") -> tqdm:
        """A second bar below the main one for a sub-task (e.g. a latent-model phase):
        shown only when the main bar is, erased when closed (``leave=False``), so the main
        bar keeps its line and ``message`` still prints above both."""
        return tqdm(
            total=total,
            desc=desc,
            unit=unit,
            dynamic_ncols=True,
            disable=self._bar.disable,
            mininterval=1.0,
            position=1,
            leave=False,
        )

    def message(self, text: str) -> None:
        self._bar.write(text)

    def close(self) -> None:
        self._bar.close()
        if self._writer is not None:
            self._writer.close()
