"""`drive plot FILE.csv`: the signals of a `drive dump` CSV over time.

The file is the one ``drive dump --out`` writes (``timestamp``, ``message``, ``node``, then one
column per signal; a row fills only its message's signals). Every panel whose signals are in
the file is drawn: speed, currents, voltages, observer outputs; time runs from the first row.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer

from cli.common import NODE, fail, in_range_or_fail, path_option, stderr

IMAGE_SUFFIXES = (".png", ".svg", ".pdf")
"""What ``drive plot --out`` writes (matplotlib's Agg backend, by the suffix)."""


@dataclass(frozen=True, slots=True)
class Panel:
    """One axes of the figure: a title, a unit and the signals drawn on it."""

    title: str
    unit: str
    signals: tuple[str, ...]


PANELS: tuple[Panel, ...] = (
    Panel("speed", "r/min", ("speed_rpm", "speed_ref_rpm")),
    Panel("rotor-frame currents", "A", ("i_d", "i_q", "i_q_ref")),
    Panel("phase currents", "A", ("i_a", "i_b")),
    Panel("rotor-frame voltages", "V", ("u_d", "u_q")),
    Panel("stationary-frame voltages", "V", ("u_alpha", "u_beta")),
    Panel("current disturbance observer", "A/s", ("g_d_hat", "g_q_hat")),
    Panel("ADRC total disturbance", "rad/s²", ("f_hat",)),
    Panel("ADRC observer bandwidth", "rad/s", ("w_c0",)),
)
"""Everything ``drive plot`` knows how to draw, top to bottom."""


class DumpFileError(ValueError):
    """The file is not a readable `drive dump` CSV; ``str`` is one line."""


@dataclass(frozen=True, slots=True)
class Series:
    """One signal's samples: time from the first row of the file, s, and values."""

    t: list[float]
    values: list[float]


def read_dump_csv(path: Path, wanted: set[str], node: int | None = None) -> dict[str, Series]:
    """The samples of the wanted signals present in a dump CSV.

    Parameters
    ----------
    path : Path
        A CSV written by ``drive dump --out``.
    wanted : set of str
        Signal names to read; absent columns are skipped.
    node : int, optional
        Only the rows of this node (a shared bus); all rows by default.

    Returns
    -------
    dict of str to Series
        Per signal found with at least one value.

    Raises
    ------
    DumpFileError
        Unreadable file, no ``timestamp`` column, or a cell that is not a number.
    """
    try:
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None or "timestamp" not in header:
                raise DumpFileError(f"{path}: not a drive dump CSV (no timestamp column)")
            t_col = header.index("timestamp")
            node_col = header.index("node") if node is not None and "node" in header else None
            columns = [(i, name) for i, name in enumerate(header) if name in wanted]
            series = {name: Series([], []) for _, name in columns}
            t0: float | None = None
            for line, row in enumerate(reader, start=2):
                if not row:
                    continue
                try:
                    t = float(row[t_col])
                    if t0 is None:
                        t0 = t
                    if node_col is not None and int(row[node_col]) != node:
                        continue
                    for i, name in columns:
                        cell = row[i] if i < len(row) else ""
                        if cell:
                            s = series[name]
                            s.values.append(float(cell))
                            s.t.append(t - t0)
                except (ValueError, IndexError) as exc:
                    raise DumpFileError(f"{path}:{line}: not a number ({exc})") from None
    except OSError as exc:
        raise DumpFileError(f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise DumpFileError(f"{path}: not a text CSV file") from None
    except csv.Error as exc:
        raise DumpFileError(f"{path}: bad CSV ({exc})") from None
    return {name: s for name, s in series.items() if s.values}


def plot_dump(series: dict[str, Series], title: str, path: Path) -> list[Panel]:
    """Draw every panel that has data into a PNG; return the panels drawn."""
    import matplotlib.pyplot as plt

    from cli.plots import save_figure

    panels = [p for p in PANELS if any(s in series for s in p.signals)]
    fig, axes = plt.subplots(
        len(panels), 1, figsize=(9, 2.2 * len(panels) + 0.6), sharex=True, squeeze=False
    )
    for ax, panel in zip(axes[:, 0], panels, strict=True):
        for name in panel.signals:
            if name in series:
                s = series[name]
                ax.plot(s.t, s.values, lw=0.8, label=name)
        ax.set_ylabel(panel.unit)
        ax.set_title(panel.title, fontsize=9, loc="left")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path)
    return panels


def plot(
    file: Annotated[Path, typer.Argument(help="A CSV written by `drive dump --out`.")],
    out: Annotated[
        str | None, typer.Option("--out", "-o", help="PNG to write (default: FILE.png).")
    ] = None,
    node: Annotated[
        int | None, typer.Option("--node", help="Only this node's rows (shared bus).")
    ] = None,
) -> None:
    """Draw speed, currents, voltages and observer outputs of a dump CSV over time."""
    if node is not None:
        in_range_or_fail("--node", node, NODE)
    target = path_option("--out", out) or file.with_suffix(".png")
    if target.suffix.lower() not in IMAGE_SUFFIXES:
        fail(f"--out {target}: give one of {', '.join(IMAGE_SUFFIXES)}")
    if not target.parent.is_dir():
        fail(f"cannot write {target}: directory {target.parent} does not exist")
    wanted = {name for p in PANELS for name in p.signals}
    try:
        series = read_dump_csv(file, wanted, node)
    except DumpFileError as exc:
        fail(str(exc))
    if not series:
        fail(f"{file}: none of the plotted signals ({', '.join(sorted(wanted))}) has a value")
    bad = [n for n, s in series.items() if not all(math.isfinite(v) for v in s.values)]
    if bad:
        fail(f"{file}: non-finite values in {', '.join(bad)}")
    try:
        plot_dump(series, file.name, target)
    except OSError as exc:
        fail(f"cannot write {target}: {exc.strerror or exc}")
    stderr.print(f"wrote {target}", highlight=False, soft_wrap=True)
