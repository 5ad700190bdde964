"""Sweep configs: YAML -> a validated :class:`SweepConfig`, its grid, the resolved config.

A config names a robot, a grid of targets (the Cartesian product of its axes, in the order
they are written), the collocation and solver settings, the chunk size, the warm-start mode
and the output folder (README: "Sweeps and the gait library"). Every problem is reported as
one :class:`~hzdjax.errors.ConfigError` naming the file, the field as a dotted path
(``grid.speed.linspace``) and the problem, before anything is written.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    StrictBool,
    StrictFloat,
    StrictInt,
    ValidationError,
    field_validator,
    model_validator,
)

from hzdjax.collocation.gait import TARGETS, GaitConfig
from hzdjax.errors import ConfigError, HzdError

POSITIVE = ("step_length", "speed")  # required, > 0 (T = step_length / speed)
# > 0 too: at clearance 0 the mid-step height row is the swing foot's ground row again (two
# identical rows: when active, a rank-deficient Jacobian); the other targets >= 0
STRICT = {**dict.fromkeys(POSITIVE, ""), "clearance": " (at 0 the mid-step clearance row "
          "repeats the swing foot's height row >= 0: a degenerate NLP)"}  # fmt: skip
CLI_FLAGS = {"output": "--out", "solver.backend": "--backend", "chunk": "--chunk",
             "devices": "--devices"}  # fmt: skip


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_default=True)


class Axis(_Model):
    """One grid axis: ``{linspace: [start, stop, num]}`` or ``{values: [v0, v1, ...]}``."""

    linspace: list[Any] | None = None
    values: list[StrictFloat] | None = Field(None, min_length=1)

    @field_validator("linspace")
    @classmethod
    def _linspace(cls, v):
        if v is None:
            return v
        if len(v) != 3:
            raise ValueError(f"expected [start, stop, num], got {v!r}")
        start, stop, num = v
        for name, x in (("start", start), ("stop", stop)):
            if isinstance(x, bool) or not isinstance(x, int | float) or not np.isfinite(x):
                raise ValueError(f"{name} must be a finite number, got {x!r}")
        if isinstance(num, bool) or not isinstance(num, int):
            raise ValueError(f"num must be an integer, got {num!r}")
        if num < 1:
            raise ValueError(f"num must be >= 1, got {num}")
        if num > 1 and not start < stop:
            raise ValueError(f"empty or reversed range: start {start} must be < stop {stop}")
        return [float(start), float(stop), int(num)]

    @field_validator("values")
    @classmethod
    def _values(cls, v):
        if v is not None and not np.all(np.diff(v) > 0):
            raise ValueError(f"values must be strictly increasing, got {v!r}")
        return v

    @model_validator(mode="after")
    def _one(self):
        if (self.linspace is None) == (self.values is None):
            raise ValueError("give exactly one of linspace: [start, stop, num] or values: [...]")
        return self

    def points(self) -> np.ndarray:
        if self.values is not None:
            return np.asarray(self.values, dtype=float)
        start, stop, num = self.linspace
        return np.linspace(start, stop, num)

    @property
    def key(self) -> str:
        return "linspace" if self.linspace is not None else "values"

    def dump(self) -> dict:
        return {self.key: list(self.linspace if self.linspace is not None else self.values)}


class Targets(_Model):
    """Fixed values of the targets that are not grid axes (defaults from the robot)."""

    step_length: StrictFloat | None = Field(None, gt=0)
    speed: StrictFloat | None = Field(None, gt=0)
    step_width: StrictFloat | None = Field(None, ge=0)
    clearance: StrictFloat | None = Field(None, gt=0)  # see STRICT


class Collocation(_Model):
    intervals: StrictInt = Field(10, ge=2)
    scheme: Literal["hermite_simpson", "trapezoidal"] = "hermite_simpson"
    degree: StrictInt = Field(5, ge=3)
    hessian_chunk: StrictInt = Field(16, ge=0)  # tangents at a time in node Hessians (memory)


class Limits(_Model):
    torque_scale: StrictFloat = Field(1.0, gt=0)
    # least sideways distance between the feet (m; 3D robots; default the feet's widths
    # plus 2 cm, written when resolved): GaitConfig.foot_gap
    foot_gap: StrictFloat | None = Field(None, ge=0)
    # bound (m/s) on the swing foot's velocity components at touchdown (GaitConfig)
    touchdown_speed: StrictFloat | None = Field(None, gt=0)
    # bounds (s) on the step time T = step_length / speed (GaitConfig.T_min, T_max): every
    # grid point's T must lie strictly inside them (checked when loaded)
    step_time: tuple[StrictFloat, StrictFloat] = (GaitConfig.T_min, GaitConfig.T_max)

    @field_validator("step_time")
    @classmethod
    def _step_time(cls, v):
        if not 0 < v[0] < v[1]:
            raise ValueError(f"expected [min, max] with 0 < min < max (s), got {list(v)}")
        return v


class Solver(_Model):
    backend: Literal["jax", "ipopt"] = "jax"
    tol: StrictFloat = Field(1e-8, gt=0)
    max_iter: StrictInt = Field(500, ge=1)
    # the objective factor both backends apply internally (IPOPT's obj_scaling_factor);
    # default: the cost's (hzdjax.collocation.gait.OBJECTIVE_SCALE), written when resolved
    objective_scale: StrictFloat | None = Field(None, gt=0)
    polish: StrictBool = True  # jax: feasibility-only steps once optimal to tol (solver/ipm.py)
    # jax: the Newton matrix's test, "curvature" (inertia-free) or "inertia" (IPOPT's: the
    # KKT matrix's negative eigenvalues counted; dearer, closer to IPOPT's path)
    inertia: Literal["curvature", "inertia"] = "curvature"
    # jax: the KKT system's stage chain eliminated "forward" or from both ends at once
    # ("two_ended": ~10 % off a GPU iteration, a longer compile); "auto": two_ended on a GPU,
    # forward on a CPU (IpmOptions.elimination)
    elimination: Literal["auto", "forward", "two_ended"] = "auto"
    # jax: one batch of `chunk` slots kept full across the chunks, each slot taking the next
    # point as its own stops (IpmSolver.solve_stream), instead of chunk after chunk (each as
    # long as its slowest point); checkpoints still per chunk; generic warm starts only.
    # Default (None): on where it applies (jax backend, generic warm starts), written so
    # into the resolved config
    stream: StrictBool | None = None


class WarmStart(_Model):
    """``generic`` or ``continuation`` (optionally ``{mode: continuation, seed: [i, j]}``,
    the seed a grid multi-index; default the grid centre)."""

    mode: Literal["generic", "continuation"] = "generic"
    seed: list[StrictInt] | None = None

    @model_validator(mode="before")
    @classmethod
    def _short(cls, v):
        return {"mode": v} if isinstance(v, str) else v


class SweepConfig(_Model):
    robot: str
    grid: dict[str, Axis] = Field(min_length=1)
    targets: Targets = Targets()
    collocation: Collocation = Collocation()
    cost: Literal["torque", "cot"] = "torque"
    limits: Limits = Limits()
    friction: StrictFloat | None = Field(None, gt=0)
    solver: Solver = Solver()
    chunk: StrictInt = Field(64, ge=1)
    devices: Any = "all"  # "all" or N >= 1: local devices a chunk is split over (jax backend)
    warm_start: WarmStart = WarmStart()
    output: str | None = None
    _file: Path = PrivateAttr(default=Path("<input>"))

    @field_validator("devices", mode="before")
    @classmethod
    def _devices(cls, v):
        if v == "all" or (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
            return v
        raise ValueError(f"'all' or an integer >= 1, got {v!r}")

    @property
    def file(self) -> Path:
        return self._file

    @property
    def out(self) -> Path:
        return Path(self.output)

    def dump(self) -> dict:
        """Plain dict in key order (axes as written), for YAML."""
        d = self.model_dump()
        d["grid"] = {k: a.dump() for k, a in self.grid.items()}
        d["targets"] = {k: v for k, v in d["targets"].items() if v is not None}
        d["warm_start"] = {k: v for k, v in d["warm_start"].items() if v is not None}
        return d

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.dump(), sort_keys=False, default_flow_style=None)


# ---- loading ---------------------------------------------------------------------------


def load_config(path, out=None, backend=None, chunk=None, devices=None) -> SweepConfig:
    """Read and validate a sweep config; ``out``, ``backend``, ``chunk`` and ``devices``
    override the file's ``output``, ``solver.backend``, ``chunk`` and ``devices`` (the
    command line's flags)."""
    file = Path(path)
    raw = read_yaml(file)
    if not isinstance(raw, dict):
        raise ConfigError(file, "config", f"expected a mapping of keys, got {raw!r}")
    overrides = {"output": out, "solver.backend": backend, "chunk": chunk, "devices": devices}
    if out is not None:
        raw["output"] = str(out)
    if chunk is not None:
        raw["chunk"] = chunk
    if devices is not None:
        raw["devices"] = devices
    if backend is not None:
        solver = raw.setdefault("solver", {})
        if isinstance(solver, dict):
            solver["backend"] = backend
    try:
        cfg = SweepConfig.model_validate(raw)
    except ValidationError as e:
        raise _config_error(file, e, {k for k, v in overrides.items() if v is not None}) from None
    cfg._file = file
    _check(cfg, file)
    return cfg


def read_yaml(file: Path) -> Any:
    if not file.is_file():
        raise ConfigError(file, "config", "file not found" if not file.exists() else "not a file")
    try:
        text = file.read_text()
        _no_duplicates(yaml.compose(text, Loader=yaml.SafeLoader), file)
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        what = getattr(e, "problem", None) or str(e)
        raise ConfigError(file, "yaml", f"syntax error{where}: {what}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(file, "config", f"cannot read: {e}") from None


def _no_duplicates(node, file: Path, path: str = "") -> None:
    """YAML allows a key twice (the last wins); a config must not (e.g. an axis twice)."""
    if isinstance(node, yaml.MappingNode):
        seen = set()
        for k, v in node.value:
            key = str(k.value)
            field = f"{path}.{key}" if path else key
            if key in seen:
                raise ConfigError(file, field, f"duplicate key (line {k.start_mark.line + 1})")
            seen.add(key)
            _no_duplicates(v, file, field)
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            _no_duplicates(v, file, f"{path}[{i}]")


def _dotted(loc) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _config_error(file: Path, err: ValidationError, from_cli: set) -> ConfigError:
    """pydantic's errors -> one line: the first error's field and message (+ how many more)."""
    errs = err.errors()
    e = errs[0]
    loc = tuple(p for p in e["loc"] if p not in ("function-after", "function-before"))
    field = _dotted(loc)
    msg = e["msg"].removeprefix("Value error, ")
    if e["type"] == "extra_forbidden":
        allowed = _allowed_keys(loc[:-1])
        msg = "unknown key" + (f" (allowed: {', '.join(allowed)})" if allowed else "")
    elif e["type"] == "missing":
        msg = "missing field"
    elif e["type"] != "value_error" and "input" in e:
        msg += f" (got {e['input']!r})"
    if len(errs) > 1:
        msg += f" (and {len(errs) - 1} more problem{'s' if len(errs) > 2 else ''})"
    if field in from_cli:
        return ConfigError("command line", CLI_FLAGS[field], msg)
    return ConfigError(file, field, msg)


def _allowed_keys(loc) -> list[str]:
    """The keys a mapping at ``loc`` may hold."""
    if loc[:1] == ("grid",) and len(loc) == 2:
        return list(Axis.model_fields)
    model = SweepConfig
    for part in loc:
        f = model.model_fields.get(part) if isinstance(part, str) else None
        if f is None or not (
            isinstance(f.annotation, type) and issubclass(f.annotation, BaseModel)
        ):
            return []
        model = f.annotation
    return list(model.model_fields)


def _check(cfg: SweepConfig, file: Path) -> None:
    """What pydantic's types cannot say: target names, ranges, the warm-start seed."""
    for name, axis in cfg.grid.items():
        if name not in TARGETS:
            raise ConfigError(file, f"grid.{name}", f"unknown target (known: {', '.join(TARGETS)})")
        pts = axis.points()
        bad = pts[pts <= 0] if name in STRICT else pts[pts < 0]
        if bad.size:
            sign = "> 0" if name in STRICT else ">= 0"
            why = STRICT.get(name, "")
            raise ConfigError(
                file, f"grid.{name}.{axis.key}", f"{name} must be {sign}, got {bad[0]:g}{why}"
            )
        if getattr(cfg.targets, name) is not None:
            raise ConfigError(file, f"targets.{name}", "is also a grid axis (give it once)")
    for name in POSITIVE:
        if name not in cfg.grid and getattr(cfg.targets, name) is None:
            raise ConfigError(file, f"targets.{name}", "missing: give it as a grid axis or here")
    _check_step_times(cfg, file)
    seed = cfg.warm_start.seed
    shape = tuple(len(a.points()) for a in cfg.grid.values())
    if cfg.solver.stream and cfg.warm_start.mode == "continuation":
        raise ConfigError(file, "solver.stream", "needs warm_start: generic (a continuation "
                          "starts points from earlier chunks' solutions)")  # fmt: skip
    if seed is not None:
        if cfg.warm_start.mode != "continuation":
            raise ConfigError(file, "warm_start.seed", "only for mode: continuation")
        if len(seed) != len(shape) or any(not 0 <= s < n for s, n in zip(seed, shape, strict=True)):
            raise ConfigError(
                file, "warm_start.seed", f"expected a grid index within {list(shape)}, got {seed}"
            )
    from hzdjax.robot import resolve

    try:
        resolve(cfg.robot)
    except HzdError as e:
        raise ConfigError(file, "robot", f"{cfg.robot!r}: {e.problem}") from None


def _check_step_times(cfg: SweepConfig, file: Path) -> None:
    """Every grid point's step time T = step_length / speed strictly inside
    ``limits.step_time``: outside, the NLP is infeasible; on a bound, the speed equality pins
    T there (an equality and an active bound on one variable: no strictly feasible point, a
    degenerate NLP for interior-point solvers; IPOPT ran into its iteration limit at 0.15 m,
    1.0 m/s with the bound at 0.15 s)."""
    vals = {}
    for name in POSITIVE:
        a = cfg.grid.get(name)
        vals[name] = a.points() if a is not None else np.array([getattr(cfg.targets, name)])
    L, v = np.meshgrid(vals["step_length"], vals["speed"], indexing="ij")
    T = L / v
    lo, hi = cfg.limits.step_time
    bad = np.argwhere((T <= lo) | (T >= hi))
    if bad.size:
        i, j = bad[0]
        field = next((f"grid.{n}" for n in ("speed", "step_length") if n in cfg.grid),
                     "targets.speed")  # fmt: skip
        raise ConfigError(
            file, field,
            f"step_length {L[i, j]:g} m at speed {v[i, j]:g} m/s is a {T[i, j]:.4g} s step, not "
            f"strictly inside limits.step_time [{lo:g}, {hi:g}] s (widen limits.step_time or "
            f"change the grid; {len(bad)} point(s) outside)",
        )  # fmt: skip


def check_step_widths(cfg: SweepConfig, foot_gap: float, nominal: float) -> None:
    """Every step width of ``cfg`` (its grid axis, its fixed target, or else the robot's
    ``nominal`` width) strictly above the feet's least gap ``foot_gap`` (limits.foot_gap or
    the robot's default; 3D robots). The final node's gap row is width - foot_gap >= 0:
    below, the NLP is infeasible; on it, the touchdown equality pins the row on its bound
    (the degenerate case ``_check_step_times`` guards the step time against). Called once
    the robot's defaults are known (the sweep's prepare)."""
    file = cfg.file
    axis = cfg.grid.get("step_width")
    if axis is not None:
        widths, field = axis.points(), f"grid.step_width.{axis.key}"
    elif cfg.targets.step_width is not None:
        widths, field = np.array([cfg.targets.step_width]), "targets.step_width"
    else:
        widths, field = np.array([nominal]), "limits.foot_gap"
    bad = widths[widths <= foot_gap]
    if bad.size:
        what = "the robot's nominal step width" if field == "limits.foot_gap" else "step width"
        raise ConfigError(
            file, field,
            f"{what} {bad[0]:g} m is not above the feet's least gap limits.foot_gap = "
            f"{foot_gap:g} m (on it or below it no step is strictly feasible: lower "
            f"limits.foot_gap or widen the steps; {bad.size} value(s))",
        )  # fmt: skip


def check_output(out: Path, file: Path, field: str = "output") -> None:
    """The output folder is a folder we can create or write into (nothing is created)."""
    if out.exists() and not out.is_dir():
        raise ConfigError(file, field, f"{out} exists and is not a folder")
    anc = out
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise ConfigError(file, field, f"cannot create {out}: {anc} is not a folder")
    try:  # os.access says yes to root on read-only places; a probe file does not lie
        fd, probe = tempfile.mkstemp(dir=anc, prefix=".hzdjax-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise ConfigError(file, field, f"cannot write to {anc}: {e.strerror or e}") from None


# ---- the grid ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Grid:
    """Grid axes and the full target vector of every point (row-major: the first axis
    written varies slowest, like itertools.product)."""

    names: tuple[str, ...]
    values: tuple[np.ndarray, ...]
    fixed: np.ndarray  # (4,) targets of every point before the axes are applied

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.values)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def multi_index(self) -> np.ndarray:
        """(N, n_axes) grid index of every point, in flat order."""
        return np.stack(np.unravel_index(np.arange(self.size), self.shape), 1)

    def targets(self) -> np.ndarray:
        """(N, 4) targets [step_length, speed, step_width, clearance] of every point."""
        P = np.tile(self.fixed, (self.size, 1))
        idx = self.multi_index()
        for a, (name, vals) in enumerate(zip(self.names, self.values, strict=True)):
            P[:, TARGETS.index(name)] = vals[idx[:, a]]
        return P


def make_grid(cfg: SweepConfig) -> Grid:
    """The grid of a resolved config (every fixed target filled)."""
    fixed = np.array([getattr(cfg.targets, t) or 0.0 for t in TARGETS], dtype=float)
    return Grid(tuple(cfg.grid), tuple(a.points() for a in cfg.grid.values()), fixed)


def resolve_config(cfg: SweepConfig, defaults: dict) -> SweepConfig:
    """``cfg`` with every default filled: the fixed targets not on the grid (``defaults``:
    target -> value), the friction coefficient (``defaults['friction']``), the solver's
    objective scale (``defaults['objective_scale']``), ``solver.stream`` (on for the jax
    backend with generic warm starts), the feet's least gap (3D robots,
    ``defaults['foot_gap']``), the continuation
    seed (the grid centre) and the output folder (absolute)."""
    d = cfg.dump()
    for t in TARGETS:
        if t not in cfg.grid and d["targets"].get(t) is None:
            d["targets"][t] = float(defaults[t])
    if d["friction"] is None:
        d["friction"] = float(defaults["friction"])
    if d["solver"]["objective_scale"] is None:
        d["solver"]["objective_scale"] = float(defaults["objective_scale"])
    if d["solver"].get("stream") is None:
        d["solver"]["stream"] = cfg.solver.backend == "jax" and cfg.warm_start.mode == "generic"
    if d["limits"].get("foot_gap") is None and defaults.get("foot_gap") is not None:
        d["limits"]["foot_gap"] = float(defaults["foot_gap"])
    if d["warm_start"]["mode"] == "continuation" and "seed" not in d["warm_start"]:
        d["warm_start"]["seed"] = [(len(a.points()) - 1) // 2 for a in cfg.grid.values()]
    out = Path(cfg.output) if cfg.output else Path("runs") / cfg.file.stem
    d["output"] = str(out.absolute())
    res = SweepConfig.model_validate(d)
    res._file = cfg.file
    return res


def config_diff(a: dict, b: dict, prefix: str = "") -> str | None:
    """Dotted path of the first difference between two config dicts (None if equal)."""
    for k in list(a) + [k for k in b if k not in a]:
        field = f"{prefix}.{k}" if prefix else k
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            sub = config_diff(va, vb, field)
            if sub:
                return sub
        elif va != vb:
            return field
    return None
