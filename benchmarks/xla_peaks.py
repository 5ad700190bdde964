"""The peak of each XLA program in a dump folder: what is live there, largest first.

    XLA_FLAGS=--xla_dump_to=DUMP python benchmarks/bench_solve.py ... --compile-only
    python benchmarks/xla_peaks.py DUMP [--min-mb 50] [--top 40] [--out DIR]

XLA writes, for every compiled module, a ``*after_optimizations-live-range.txt`` whose last
sections list the values live at the module's memory peak ("Live ranges at N (peak)") and
the peak broken down by the JAX operation that made each value ("Stack trace breakdown").
This prints, for the modules whose peak is at least ``--min-mb``, the peak and its ``--top``
largest values and breakdown lines (and with ``--out`` writes them there, one small file a
module: what a GPU run sends back instead of the whole dump).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

PEAK = re.compile(r"^\s*Live ranges at (\d+) \(peak\):")
VALUE = re.compile(r"^\s*(\S+): (\d+) bytes \(cumulative: (\d+) bytes\)")


def peak_of(path: Path, top: int) -> tuple[int, list[str]] | None:
    """(peak bytes, report lines) of one live-range dump, or None if it has no peak."""
    lines = path.read_text(errors="replace").splitlines()
    start = next((i for i, ln in enumerate(lines) if PEAK.match(ln)), None)
    if start is None:
        return None
    values, k = [], start + 1
    while k < len(lines) and VALUE.match(lines[k]):
        m = VALUE.match(lines[k])
        values.append((int(m.group(2)), m.group(1)))
        k += 1
    total = sum(b for b, _ in values)
    out = [f"{path.name}: peak {total / 1e6:.2f} MB at instruction {PEAK.match(lines[start])[1]}, "
           f"{len(values)} values live"]  # fmt: skip
    out += [f"  {b / 1e6:10.3f} MB  {name}" for b, name in sorted(values, reverse=True)[:top]]
    rest = [ln for ln in lines[k:] if ln.strip()]
    if rest and rest[0].lstrip().startswith("Stack trace breakdown"):
        out += ["  " + ln.strip() for ln in rest[: top + 2]]
    return total, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dump")
    ap.add_argument("--min-mb", type=float, default=50.0)
    ap.add_argument("--top", type=int, default=40)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    found = []
    for f in sorted(Path(a.dump).glob("*after_optimizations-live-range.txt")):
        got = peak_of(f, a.top)
        if got and got[0] >= a.min_mb * 1e6:
            found.append(got)
    if not found:
        print(f"no module in {a.dump} peaks at {a.min_mb} MB or more")
    for _total, lines in sorted(found, key=lambda t: -t[0]):
        print("\n".join(lines), end="\n\n")
        if a.out:
            Path(a.out).mkdir(parents=True, exist_ok=True)
            name = lines[0].split(":")[0].replace("-live-range.txt", ".peak.txt")
            (Path(a.out) / name).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
