"""Any other CSV, through an explicit column mapping (a pydantic model, loadable from JSON).

Order of operations per column: value x scale (for example 0.001 for mm -> m, 1e-6 for
microseconds -> s), then the declared angle and rate units, then the declared frame. Nothing is
guessed: the quaternion order, the frame and the units are flags with defaults that match our
own convention (wxyz, enu_flu, rad, rad/s).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Literal, cast

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from cnmhe.io import _schema as S
from cnmhe.io._frames import (
    euler_zyx_to_quat,
    frd_to_flu,
    ned_to_enu,
    quat_ned_frd_to_enu_flu,
    rot_ned_frd_to_enu_flu,
)
from cnmhe.io._importers import finish, missing_issues, numeric, put, read_table
from cnmhe.io._meta import LogMeta
from cnmhe.io._validate import ValidationConfig, check_angles, raise_for_issues

# Targets a mapping may fill through `columns` (attitude goes through quaternion / euler / r_ij).
TARGETS = tuple(c for c in S.KNOWN if c not in S.QUATERNION)
_WORLD = (S.POSITION, S.VELOCITY, S.RESIDUAL)
_BODY = (S.RATE, S.ACCEL, S.MOMENT)


class ColumnSpec(BaseModel):
    """Their column name and a scale factor: ours = theirs x scale."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    column: str
    scale: float = 1.0

    @field_validator("scale")
    @classmethod
    def _finite_nonzero(cls, v: float) -> float:
        if not np.isfinite(v) or v == 0:
            raise ValueError(f"scale must be a finite non-zero number, got {v}")
        return v


class CsvMapping(BaseModel):
    """How to read a foreign CSV into the schema.

    Attributes:
        columns: our column (t, p_x, ..., thrust, motor_1, ..., context) -> their column name or
            a ColumnSpec(column, scale). Required: t, p_*, v_*, omega_*, thrust or motor_*.
        quaternion: their 4 quaternion columns, in the order they are stored.
        quat_order: what that order means: "wxyz" (scalar first) or "xyzw" (scalar last).
        euler: their [roll, pitch, yaw] columns (Z-Y-X, body to world), instead of quaternion.
        frame: "enu_flu" (ours: world z up, body FLU) or "ned_frd" (PX4 / aerospace).
        angle_unit: unit of the euler columns, "rad" or "deg".
        rate_unit: unit of omega_*, "rad/s" or "deg/s".
    Attitude: exactly one of quaternion, euler or all nine r_ij entries in columns.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")
    columns: dict[str, str | ColumnSpec]
    quaternion: list[str] | None = Field(default=None, min_length=4, max_length=4)
    quat_order: Literal["wxyz", "xyzw"] = "wxyz"
    euler: list[str] | None = Field(default=None, min_length=3, max_length=3)
    frame: Literal["enu_flu", "ned_frd"] = "enu_flu"
    angle_unit: Literal["rad", "deg"] = "rad"
    rate_unit: Literal["rad/s", "deg/s"] = "rad/s"

    @field_validator("columns")
    @classmethod
    def _known_targets(cls, v: dict) -> dict:
        bad = sorted(set(v) - set(TARGETS))
        if bad:
            raise ValueError(f"unknown target column(s) {bad}; allowed: {list(TARGETS)} (map "
                             "quaternions with 'quaternion' and 'quat_order')")
        return {k: ColumnSpec(column=s) if isinstance(s, str) else s for k, s in v.items()}

    @model_validator(mode="after")
    def _one_attitude(self) -> CsvMapping:
        has_r = all(c in self.columns for c in S.ROTATION)
        given = [n for n, ok in (("quaternion", self.quaternion is not None),
                                 ("euler", self.euler is not None), ("r_00..r_22", has_r)) if ok]
        if len(given) != 1:
            raise ValueError(f"give exactly one attitude source (quaternion, euler, or all of "
                             f"r_00..r_22 in columns); got {given or 'none'}")
        return self

    @property
    def specs(self) -> dict[str, ColumnSpec]:
        """`columns` with every entry a ColumnSpec (the validator has turned names into specs)."""
        return cast(dict[str, ColumnSpec], self.columns)

    def spec(self, target: str) -> ColumnSpec | None:
        return self.specs.get(target)


def import_csv(path: str | os.PathLike, mapping: CsvMapping | dict, meta: LogMeta,
               config: ValidationConfig | None = None) -> S.FlightLog:
    """Import a foreign CSV through `mapping` (a CsvMapping or its dict / JSON form).

    Raises LogValidationError naming every missing source column and every schema problem.
    """
    m = mapping if isinstance(mapping, CsvMapping) else CsvMapping.model_validate(mapping)
    path = Path(path)
    source = path.name
    frame = read_table(path, config)
    needed = [s.column for s in m.specs.values()] + (m.quaternion or []) + (m.euler or [])
    raise_for_issues(missing_issues(frame.columns, needed, source, "named in the mapping"))

    cols: dict[str, np.ndarray] = {}
    for target, s in m.specs.items():
        if target == S.CONTEXT:
            cols[target] = frame[s.column].astype(str).to_numpy(object)
        elif target == S.VALID:
            cols[target] = numeric(frame, s.column) != 0
        else:
            cols[target] = numeric(frame, s.column, s.scale)
    if m.rate_unit == "deg/s":
        for c in S.RATE:
            if c in cols:
                cols[c] = np.deg2rad(cols[c])
    issues = []
    if m.quaternion is not None:
        q = np.stack([numeric(frame, c) for c in m.quaternion], -1)
        put(cols, S.QUATERNION, q if m.quat_order == "wxyz" else np.roll(q, 1, axis=-1))
    elif m.euler is not None:
        angles = [numeric(frame, c) for c in m.euler]
        if m.angle_unit == "rad":
            for c, a in zip(m.euler, angles, strict=True):
                issues += check_angles(a, c, source, cols.get(S.TIME), config)
        else:
            angles = [np.deg2rad(a) for a in angles]
        put(cols, S.QUATERNION, euler_zyx_to_quat(*angles))
    if m.frame == "ned_frd":
        for group, convert in [(g, ned_to_enu) for g in _WORLD] + [(g, frd_to_flu) for g in _BODY]:
            if all(c in cols for c in group):
                put(cols, group, convert(np.stack([cols[c] for c in group], -1)))
        if all(c in cols for c in S.QUATERNION):
            q = np.stack([cols[c] for c in S.QUATERNION], -1)
            put(cols, S.QUATERNION, quat_ned_frd_to_enu_flu(q))
        elif all(c in cols for c in S.ROTATION):
            R = np.stack([cols[c] for c in S.ROTATION], -1).reshape(-1, 3, 3)
            put(cols, S.ROTATION, rot_ned_frd_to_enu_flu(R).reshape(-1, 9))
    meta = dataclasses.replace(meta, source=meta.source or f"csv: {source}", notes={
        **meta.notes, "importer": "import_csv", "mapping": m.model_dump(mode="json")})
    return finish(cols, meta, source, config, issues)
