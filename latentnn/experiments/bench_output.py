"""Figures of ``latentnn bench``: one row type, a printed table, CSV and markdown.

Every figure is the median of ``repeats`` measurements with their min and max.
Rates are derived from times, so the median rate is the rate of the median time
and min/max come from the slowest/fastest repeat.
"""

from __future__ import annotations

import csv
import datetime
import os
import platform
import statistics
from collections.abc import Sequence
from dataclasses import astuple, dataclass, fields
from pathlib import Path

import torch


@dataclass
class Figure:
    """One measured quantity: ``median`` (and ``min`` <= median <= ``max``) in ``unit``."""

    section: str
    name: str
    setting: str
    median: float
    min: float
    max: float
    unit: str
    repeats: int

    @classmethod
    def of(cls, section: str, name: str, setting: str, values: Sequence[float], unit: str):
        """From raw per-repeat values."""
        v = [float(x) for x in values]
        return cls(section, name, setting, statistics.median(v), min(v), max(v), unit, len(v))

    @classmethod
    def rate(
        cls,
        section: str,
        name: str,
        setting: str,
        ms: tuple[float, float, float],
        per_call: float,
        unit: str,
        repeats: int,
    ):
        """From (median, min, max) milliseconds per call of something done ``per_call``
        times per call; the fastest call gives the max rate."""
        med, lo, hi = ms
        k = 1000.0 * per_call
        return cls(section, name, setting, k / med, k / hi, k / lo, unit, repeats)

    @classmethod
    def exact(cls, section: str, name: str, setting: str, value: float, unit: str):
        """A computed (not timed) quantity."""
        return cls(section, name, setting, value, value, value, unit, 1)


COLUMNS = tuple(f.name for f in fields(Figure))
_WIDTHS = (8, 16, 44, 10, 10, 10, 16, 7)


def fmt(x: float) -> str:
    if x >= 1000:
        return f"{x:,.0f}"
    if x >= 10:
        return f"{x:.1f}"
    return f"{x:.3g}"


def _cells(f: Figure) -> list[str]:
    nums = [fmt(f.median), fmt(f.min), fmt(f.max)]
    return [f.section, f.name, f.setting, *nums, f.unit, str(f.repeats)]


def format_row(cells: Sequence[str]) -> str:
    out = []
    for i, (cell, w) in enumerate(zip(cells, _WIDTHS)):
        out.append(cell.rjust(w) if 3 <= i <= 5 or i == 7 else cell.ljust(w))
    return " ".join(out).rstrip()


def table_header() -> str:
    return format_row(list(COLUMNS)) + "\n" + "-" * (sum(_WIDTHS) + len(_WIDTHS) - 1)


def table_row(f: Figure) -> str:
    return format_row(_cells(f))


def write_csv(path: Path, figures: Sequence[Figure]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for f in figures:
            row = list(astuple(f))
            row[3:6] = [float(f"{x:.6g}") for x in row[3:6]]
            w.writerow(row)


def write_dict_rows(path: Path, rows: Sequence[dict]) -> None:
    """CSV of dict rows (header from the first row's keys); creates the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def machine_lines(threads: int) -> list[str]:
    cuda = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    return [
        f"- machine: {platform.processor() or platform.machine()} ({platform.platform()})",
        f"- cores: {len(os.sched_getaffinity(0))} usable of {os.cpu_count()}; "
        f"torch threads: {threads}",
        f"- torch {torch.__version__}; CUDA device: {cuda}",
        f"- date: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}",
    ]


def write_markdown(
    path: Path,
    figures: Sequence[Figure],
    command: str,
    threads: int,
    notes: Sequence[str],
    section_docs: dict[str, str],
) -> None:
    lines = ["# Throughput", "", f"Command: `{command}`", "", *machine_lines(threads), ""]
    lines += [
        "Each figure is the median of `repeats` measurements, with the min and max. "
        "Other load on the machine slows the median first; the fastest repeat (max of a "
        "rate, min of a time) is the cleanest figure.",
        "",
    ]
    for section in dict.fromkeys(f.section for f in figures):
        lines += [f"## {section}", ""]
        if section in section_docs:
            lines += [section_docs[section], ""]
        lines += ["| name | setting | median | min | max | unit | repeats |", "|---" * 7 + "|"]
        for f in figures:
            if f.section == section:
                c = _cells(f)
                lines.append("| " + " | ".join(c[1:]) + " |")
        lines.append("")
    if notes:
        lines += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    path.write_text("\n".join(lines))
