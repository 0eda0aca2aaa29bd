"""The context space: named contexts, their physical parameters and a [0, 1]^d embedding.

The GP and the generalisation-gap distance of the paper (its Eqs. 6-7, c in R^d) act on the
embedding, never on raw units: the notes measured that unnormalised contexts (m/s next to degrees)
with an RBF length scale of 1 select worse than random. Every dimension is therefore mapped to
[0, 1] by a stored range (lo, hi), so a distance of 1 means "one full range apart".
"""

from __future__ import annotations

import itertools
import json
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from jaxtyping import Float
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from cnmhe.world import CONTEXTS

Embedding = Literal["wind3d", "paper2d"]
EMBEDDINGS: tuple[str, ...] = ("wind3d", "paper2d")

# The paper's direction list; the 1-D code of the "paper2d" embedding is the position in it.
DIRECTIONS: tuple[str, ...] = (
    "none", "left_crosswind", "right_crosswind", "headwind", "tailwind", "updraft", "downdraft",
)
LEVELS: tuple[str, ...] = ("none", "low", "high")


def pairwise_distances(a: Float[np.ndarray, "n d"],
                       b: Float[np.ndarray, "m d"]) -> Float[np.ndarray, "n m"]:
    """Euclidean distances ||a_i - b_j|| between two sets of embedded contexts (NumPy)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.sqrt(np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1))


@dataclass(frozen=True, eq=False)
class ContextSpace:
    """A finite set of candidate contexts (NumPy; built once, before any compilation).

    Attributes:
        names: (n,) unique context names (the model trained on a context carries its name).
        params: (n,) physical parameters of each context, name -> float, SI units.
        dims: (d,) names of the embedded parameters.
        features: (n, d) the embedded parameters in physical units.
        lo, hi: (d,) normalisation range of each dimension (physical units).
        embedding: (n, d) (features - lo) / (hi - lo), in [0, 1]; a dimension with lo == hi
            (a constant parameter) sits at 0.5.
        description: free text (the embedding choice, the config file it came from).
    """

    names: tuple[str, ...]
    params: tuple[dict[str, float], ...]
    dims: tuple[str, ...]
    features: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    embedding: np.ndarray
    description: str = ""

    def __post_init__(self):
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "dims", tuple(self.dims))
        for field in ("features", "lo", "hi", "embedding"):  # private, read-only copies
            arr = np.array(getattr(self, field), dtype=float)
            arr.setflags(write=False)  # the space is shared by reference: keep it immutable
            object.__setattr__(self, field, arr)
        n, d = len(self.names), len(self.dims)
        if n < 2:
            what = "is empty" if n == 0 else f"has a single context {self.names[0]!r}"
            raise ValueError(f"contexts: the space {what}; selection needs at least two")
        if not all(isinstance(name, str) and name for name in self.names):
            raise ValueError(f"contexts: every name must be a non-empty string, got "
                             f"{list(self.names)}")
        dup = sorted({name for name in self.names if self.names.count(name) > 1})
        if dup:
            raise ValueError(f"contexts: duplicate context names {dup}")
        if len(self.params) != n:
            raise ValueError(f"ContextSpace.params has {len(self.params)} entries for {n} names")
        for field, shape in (("features", (n, d)), ("embedding", (n, d)), ("lo", (d,)),
                             ("hi", (d,))):
            arr = getattr(self, field)
            if arr.shape != shape:
                raise ValueError(f"ContextSpace.{field} must have shape {shape}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"ContextSpace.{field} has non-finite values")
        if np.any(self.embedding < 0) or np.any(self.embedding > 1):
            raise ValueError("ContextSpace.embedding must lie in [0, 1] per dimension, got range "
                             f"[{self.embedding.min():g}, {self.embedding.max():g}]")

    @property
    def n(self) -> int:
        """Number of candidate contexts."""
        return len(self.names)

    @property
    def d(self) -> int:
        """Dimension of the embedding."""
        return len(self.dims)

    def index(self, name: str) -> int:
        """Position of a context by name; ValueError listing the known names otherwise."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"unknown context {name!r}; known: {', '.join(self.names)}") from None

    def distances(self) -> Float[np.ndarray, "n n"]:
        """(n, n) Euclidean distances between embedded contexts (the ||c - c'|| of Eq. 6)."""
        return pairwise_distances(self.embedding, self.embedding)

    def centre_index(self) -> int:
        """The context nearest the centre of the embedding box (lowest index on ties).

        MBTL's and Algorithm 1's first pick: no model exists yet, so no acquisition can be formed.
        """
        dist = np.linalg.norm(self.embedding - 0.5, axis=1)
        return int(np.argmin(dist))

    @classmethod
    def from_features(cls, names: Sequence[str], features, dims: Sequence[str],
                      params: Sequence[Mapping[str, float]] | None = None,
                      bounds: Mapping[str, tuple[float, float]] | None = None,
                      description: str = "") -> ContextSpace:
        """Normalise raw features (n, d) to [0, 1] per dimension and build the space.

        Args:
            names: (n,) context names.
            features: (n, d) physical values of the embedded parameters.
            dims: (d,) their names.
            params: (n,) full parameter dicts; default: the features by dimension name.
            bounds: dimension -> (lo, hi) normalisation range; default the data's min and max.
                A value outside its given range is a ValueError.
        """
        features = np.array(features, dtype=float)
        if features.ndim != 2 or features.shape[1] != len(dims):
            raise ValueError(f"features must have shape (n, {len(dims)}), got {features.shape}")
        if not np.all(np.isfinite(features)):
            raise ValueError("features has non-finite values; every parameter must be finite")
        bounds = dict(bounds or {})
        unknown = sorted(set(bounds) - set(dims))
        if unknown:
            raise ValueError(f"bounds: {unknown} are not embedded dimensions; embedded: "
                             f"{list(dims)}")
        lo, hi = features.min(axis=0), features.max(axis=0)
        for j, dim in enumerate(dims):
            if dim not in bounds:
                continue
            b_lo, b_hi = (float(v) for v in bounds[dim])
            if not (np.isfinite(b_lo) and np.isfinite(b_hi) and b_lo < b_hi):
                raise ValueError(f"bounds.{dim} = ({b_lo}, {b_hi}) must be finite with lo < hi")
            tol = 1e-9 * (b_hi - b_lo)  # round-off (e.g. a rotated wind vector) is not "outside"
            outside = [names[int(i)] for i in np.flatnonzero((features[:, j] < b_lo - tol)
                                                        | (features[:, j] > b_hi + tol))]
            if outside:
                raise ValueError(f"bounds.{dim} = ({b_lo:g}, {b_hi:g}): contexts {outside} lie "
                                 "outside it; widen the range or fix the values")
            lo[j], hi[j] = b_lo, b_hi
        width = hi - lo
        safe = np.where(width > 0, width, 1.0)
        # a constant dimension carries no information: put it mid-box so it changes no distance
        embedding = np.where(width > 0, (features - lo) / safe, 0.5)
        embedding = np.clip(embedding, 0.0, 1.0)  # remove round-off just outside [0, 1]
        if params is None:
            params = [dict(zip(dims, map(float, row), strict=True)) for row in features]
        return cls(tuple(names), tuple(dict(p) for p in params), tuple(dims), features, lo, hi,
                   embedding, description)

    @classmethod
    def from_params(cls, names: Sequence[str], params: Sequence[Mapping[str, float]],
                    embed: Sequence[str] | None = None,
                    bounds: Mapping[str, tuple[float, float]] | None = None,
                    description: str = "") -> ContextSpace:
        """A space from named parameter dicts; `embed` picks the embedded parameters (default
        all, in the first context's order). Every context must define the same parameters."""
        if len(names) != len(params):
            raise ValueError(f"names ({len(names)}) and params ({len(params)}) differ in length")
        if not params:
            raise ValueError("contexts: the space is empty; selection needs at least two")
        keys = list(params[0])
        for name, p in zip(names, params, strict=True):
            if set(p) != set(keys):
                raise ValueError(f"contexts.{name}.params: every context must define the same "
                                 f"parameters {sorted(keys)}, got {sorted(p)}")
        dims = list(embed) if embed is not None else keys
        if not dims:
            raise ValueError("embed: give at least one parameter to embed")
        unknown = [k for k in dims if k not in keys]
        if unknown:
            raise ValueError(f"embed: unknown parameters {unknown}; known: {keys}")
        if len(set(dims)) != len(dims):
            raise ValueError(f"embed: duplicate parameters in {dims}")
        features = [[float(p[k]) for k in dims] for p in params]
        return cls.from_features(names, features, dims, params, bounds, description)

    @classmethod
    def paper(cls, embedding: Embedding = "wind3d", contexts: Sequence | None = None
              ) -> ContextSpace:
        """The paper's 13 wind contexts (no wind, six directions x two levels).

        Args:
            embedding: "wind3d" (default): the mean wind velocity in the flight frame (forward,
                left, up; forward = against the headwind), every axis normalised by the same
                symmetric range [-s_max, s_max] (s_max the largest speed). No wind sits exactly
                at the centre (0.5, 0.5, 0.5), opposite directions are far apart, and the
                common range keeps distances isotropic (rotation invariant). The default
                because a 1-D direction code imposes an arbitrary order (right crosswind one
                step from headwind, left crosswind two) and leaves no wind at a corner.
                "paper2d": the paper's c in R^2 (direction, speed): direction as its position
                in DIRECTIONS / 6, speed / s_max. No wind sits at the corner (0, 0).
            contexts: objects with the attributes of cnmhe.world.Context (name, direction,
                level, speed, wind_dir_w); default cnmhe.world.CONTEXTS.
        """
        if embedding not in EMBEDDINGS:
            raise ValueError(f"embedding must be one of {EMBEDDINGS}, got {embedding!r}")
        if contexts is None:
            contexts = CONTEXTS
        contexts = list(contexts)
        for ctx in contexts:
            if ctx.direction not in DIRECTIONS or ctx.level not in LEVELS:
                raise ValueError(f"context {ctx.name!r}: direction {ctx.direction!r} / level "
                                 f"{ctx.level!r} not in {DIRECTIONS} / {LEVELS}")
        speeds = np.array([float(ctx.speed) for ctx in contexts])
        s_max = float(speeds.max()) if len(speeds) else 0.0
        if not s_max > 0:
            raise ValueError("contexts: every speed is zero; the wind embedding needs one wind")
        wind_w = np.array([float(c.speed) * np.asarray(c.wind_dir_w, float) for c in contexts])
        wind_f = wind_w @ _flight_frame(contexts)  # columns of R_wf: world -> flight components
        names = [ctx.name for ctx in contexts]
        params = [{
            "speed": float(ctx.speed), **dict(zip(("wind_x_w", "wind_y_w", "wind_z_w"),
                                                  map(float, w), strict=True)),
            **dict(zip(("wind_fwd", "wind_left", "wind_up"), map(float, f), strict=True)),
            "direction_code": float(DIRECTIONS.index(ctx.direction)),
            "level_code": float(LEVELS.index(ctx.level)),
        } for ctx, w, f in zip(contexts, wind_w, wind_f, strict=True)]
        if embedding == "wind3d":
            dims = ("wind_fwd", "wind_left", "wind_up")
            bounds = {k: (-s_max, s_max) for k in dims}
            text = "paper contexts, wind velocity in the flight frame / s_max (wind3d)"
        else:
            dims = ("direction_code", "speed")
            bounds = {"direction_code": (0.0, len(DIRECTIONS) - 1.0), "speed": (0.0, s_max)}
            text = "paper contexts, (direction code, speed) as in the paper (paper2d)"
        feats = [[p[k] for k in dims] for p in params]
        return cls.from_features(names, feats, dims, params, bounds, text)

    @classmethod
    def from_config(cls, path: str | os.PathLike) -> ContextSpace:
        """A user-defined space from a JSON (.json) or TOML (.toml) file.

        Schema (unknown keys are errors, every number must be finite):
            description = "..."                       # optional
            embed = ["wind_speed", "payload_mass"]    # optional, default: all parameters
            [[contexts]]                              # named discrete contexts
            name = "calm"
            params = { wind_speed = 0.0, payload_mass = 0.0 }
            [grid]                                    # and/or a grid over continuous ranges
            ranges.wind_speed = { lo = 0.0, hi = 3.0, num = 4 }
            fixed = { payload_mass = 0.01 }           # extra parameters held on the grid
            [bounds]                                  # optional normalisation ranges
            wind_speed = { lo = 0.0, hi = 4.0 }
        Grid points are named "param=value,..." and every context must define the same
        parameters. Errors (empty, single point, duplicates, bad values) name the field.
        """
        path = Path(path)
        try:
            if path.suffix == ".json":
                raw = json.loads(path.read_text())
            elif path.suffix == ".toml":
                raw = tomllib.loads(path.read_text())
            else:
                raise ValueError(f"context space config {path.name}: suffix must be .json or "
                                 f".toml, got {path.suffix!r}")
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as err:
            raise ValueError(f"context space config {path.name}: not valid {path.suffix[1:]}: "
                             f"{err}") from None
        try:
            cfg = _SpaceCfg.model_validate(raw)
        except ValidationError as err:
            e = err.errors()[0]
            loc = ".".join(str(x) for x in e["loc"]) or "(top level)"
            raise ValueError(f"context space config {path.name}: field {loc}: {e['msg']} "
                             f"(got {e.get('input')!r})") from None
        names = [c.name for c in cfg.contexts]
        params = [dict(c.params) for c in cfg.contexts]
        if cfg.grid is not None:
            both = sorted(set(cfg.grid.ranges) & set(cfg.grid.fixed))
            if both:
                raise ValueError(f"context space config {path.name}: field grid.fixed: {both} "
                                 "are also grid ranges; a parameter is either swept or fixed")
            axes = {k: np.linspace(r.lo, r.hi, r.num) for k, r in cfg.grid.ranges.items()}
            size = len(names) + math.prod(r.num for r in cfg.grid.ranges.values())
            if size > MAX_CONTEXTS:
                raise ValueError(f"context space config {path.name}: field grid: {size} contexts "
                                 f"exceed the limit of {MAX_CONTEXTS}; use a coarser grid")
            for values in itertools.product(*axes.values()):
                point = dict(zip(axes, map(float, values), strict=True))
                names.append(",".join(f"{k}={v:g}" for k, v in point.items()))
                params.append(point | dict(cfg.grid.fixed))
        bounds = {k: (b.lo, b.hi) for k, b in cfg.bounds.items()}
        try:
            return cls.from_params(names, params, cfg.embed, bounds,
                                   cfg.description or f"from {path.name}")
        except ValueError as err:
            raise ValueError(f"context space config {path.name}: {err}") from None


MAX_CONTEXTS = 2000  # the acquisition holds an (n, n) distance matrix


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True, frozen=True)


class _ContextCfg(_Strict):
    name: str = Field(min_length=1)
    params: dict[str, float] = Field(min_length=1)


class _RangeCfg(_Strict):
    lo: float
    hi: float
    num: int = Field(ge=1, le=MAX_CONTEXTS)

    @model_validator(mode="after")
    def _ordered(self):
        if self.lo > self.hi or (self.lo == self.hi and self.num > 1):
            raise ValueError(f"need lo < hi (or lo == hi with num = 1), got lo={self.lo}, "
                             f"hi={self.hi}, num={self.num}")
        return self


class _GridCfg(_Strict):
    ranges: dict[str, _RangeCfg] = Field(min_length=1)
    fixed: dict[str, float] = {}


class _BoundsCfg(_Strict):
    lo: float
    hi: float


class _SpaceCfg(_Strict):
    description: str = ""
    contexts: list[_ContextCfg] = []
    grid: _GridCfg | None = None
    embed: list[str] | None = None
    bounds: dict[str, _BoundsCfg] = {}


def _flight_frame(contexts) -> np.ndarray:
    """(3, 3) R_wf whose columns are the flight frame's forward, left, up axes in the world.

    Forward is against the headwind's air motion (a headwind blows at the flying drone); without
    a headwind context the world axes are used.
    """
    head = [c for c in contexts if c.direction == "headwind"]
    if not head:
        return np.eye(3)
    fwd = -np.asarray(head[0].wind_dir_w, float)
    fwd = np.array([fwd[0], fwd[1], 0.0])
    if np.linalg.norm(fwd) < 1e-9:
        return np.eye(3)
    fwd /= np.linalg.norm(fwd)
    up = np.array([0.0, 0.0, 1.0])
    return np.stack([fwd, np.cross(up, fwd), up], axis=1)
