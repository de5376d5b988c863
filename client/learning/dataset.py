"""Samples for impedance learning, from execution recordings (numpy only).

One sample per ``1 / rate_hz`` of robot time (100 Hz as in the thesis) from the ticks of the
playback skill of each recording:

* ``features`` (18): position (3) [m], orientation (3) = log(R_ref^T R_e) rotation vector [rad] with
  ``R_ref`` the end effector pointing down (the task's nominal orientation, so the vector stays far
  from the ±pi wrap), twist (6) [m/s, rad/s], external wrench O_F_ext_hat_K (6) [N, Nm] — the
  definition shared with the server (:func:`vilc.protocol.geometry.impedance_features`);
* ``dp`` = p_d - p_e (3) [m], ``dv`` = v_d - v_e (3) [m/s] (v_d = 0 in playback);
* ``f_c`` (3) [N]: the translational control force — the impedance part h_c the controller applied;
  ``f_coriolis`` (3): the Coriolis compensation it added on top, so the *total* task-space force of
  the torque command is ``f_c + f_coriolis`` (what a torque-level recording implies);
* ``k_true`` (3) [N/m]: the stiffness the controller actually used (the simulator knows it).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vilc.client.recording import Recording, RecordingError, load
from vilc.protocol import geometry

#: the task's nominal end-effector orientation: pointing down (x forward, z down)
R_REF = np.diag([1.0, -1.0, -1.0])
FEATURE_NAMES = geometry.FEATURE_NAMES


class DatasetError(ValueError):
    """A recording or sample that cannot be learned from; names the file and the row."""


@dataclass
class ImpedanceDataset:
    features: np.ndarray  # (N, 18)
    dp: np.ndarray  # (N, 3)
    dv: np.ndarray  # (N, 3)
    f_c: np.ndarray  # (N, 3)
    f_coriolis: np.ndarray  # (N, 3)
    k_true: np.ndarray  # (N, 3)
    time: np.ndarray  # (N,) robot time since the start of each demonstration's playback [s]
    demo: np.ndarray  # (N,) index of the recording each sample comes from
    sources: list[str] = field(default_factory=list)
    rate_hz: float = 100.0
    r_ref: np.ndarray = field(default_factory=lambda: R_REF.copy())

    def __len__(self) -> int:
        return int(self.features.shape[0])

    def subset(self, demos: Sequence[int]) -> "ImpedanceDataset":
        """The samples of the given demonstration indices, stacked in time (the thesis's way)."""
        mask = np.isin(self.demo, list(demos))
        return ImpedanceDataset(self.features[mask], self.dp[mask], self.dv[mask], self.f_c[mask],
                                self.f_coriolis[mask], self.k_true[mask], self.time[mask], self.demo[mask],
                                self.sources, self.rate_hz, self.r_ref)

    def identifiable(self, threshold_m: float = 1e-3) -> np.ndarray:
        """(N, 3) mask: axes whose position error exceeds ``threshold_m`` (stiffness observable)."""
        return np.abs(self.dp) > threshold_m

    def arrays(self, dtype=np.float32) -> dict[str, np.ndarray]:
        """Contiguous arrays for a PyTorch ``TensorDataset`` (or any other learner)."""
        return {k: np.ascontiguousarray(getattr(self, k), dtype=dtype)
                for k in ("features", "dp", "dv", "f_c", "f_coriolis", "k_true")}

    @staticmethod
    def concat(parts: Sequence["ImpedanceDataset"]) -> "ImpedanceDataset":
        """One dataset of ``parts``, rows in order (rate and orientation reference of the first); DatasetError for none."""
        if not parts:
            raise DatasetError("no recordings to build a dataset from")
        cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
        sources = [s for p in parts for s in p.sources]
        return ImpedanceDataset(cat("features"), cat("dp"), cat("dv"), cat("f_c"), cat("f_coriolis"), cat("k_true"),
                                cat("time"), cat("demo"), sources, parts[0].rate_hz, parts[0].r_ref)


def _skill_ticks(rec: Recording, skill_name: str | None) -> np.ndarray:
    state = rec.state
    if skill_name is None:
        ids = [sid for sid, req in rec.skills.items() if req.WhichOneof("trajectory") == "pose_playback"]
    else:
        ids = [sid for sid, req in rec.skills.items() if req.name == skill_name]
    if not ids:
        raise DatasetError(f"{rec.path}: no {'pose playback' if skill_name is None else repr(skill_name)} skill "
                           "in this recording; record the execution phase (Arm.execute_pose_trajectory)")
    return np.isin(state["skill_id"], ids)


def from_recording(rec: Recording | str | os.PathLike, demo: int = 0, rate_hz: float = 100.0,
                   skill_name: str | None = None) -> ImpedanceDataset:
    """Samples of one execution recording (its pose-playback skill, or ``skill_name``)."""
    if not isinstance(rec, Recording):
        try:
            rec = load(rec)
        except RecordingError as exc:
            raise DatasetError(str(exc)) from None
    state = rec.state
    if state["seq"].size == 0:
        raise DatasetError(f"{rec.path}: the recording has no state messages")
    rows = np.flatnonzero(_skill_ticks(rec, skill_name))
    if rows.size == 0:
        raise DatasetError(f"{rec.path}: the playback skill computed no recorded tick")
    t = state["time"][rows]
    tick = float(np.median(np.diff(t))) if rows.size > 1 else 1e-3
    rows = rows[:: max(1, int(round(1.0 / (rate_hz * tick))))]
    T = geometry.from_column_major(state["O_T_EE"][rows])
    Td = geometry.from_column_major(state["O_T_EE_d"][rows])
    twist = state["O_dP_EE"][rows]
    wrench = state["O_F_ext_hat_K"][rows]
    K = state["K"][rows].reshape(-1, 6, 6)
    ds = ImpedanceDataset(
        features=geometry.impedance_features(T, twist, wrench, R_REF),
        dp=Td[:, :3, 3] - T[:, :3, 3],
        dv=-twist[:, :3],
        f_c=state["O_F_c"][rows, :3],
        f_coriolis=state["O_F_coriolis"][rows, :3],
        k_true=np.stack([K[:, 0, 0], K[:, 1, 1], K[:, 2, 2]], axis=1),
        time=state["time"][rows] - state["time"][rows[0]],
        demo=np.full(rows.size, demo, dtype=np.int64),
        sources=[str(rec.path)],
        rate_hz=rate_hz,
    )
    check(ds)
    return ds


def from_recordings(paths: Sequence[str | os.PathLike | Recording], rate_hz: float = 100.0) -> ImpedanceDataset:
    """Stack several execution recordings; sample ``demo`` says which one each row comes from."""
    if not paths:
        raise DatasetError("no recordings given: an empty dataset cannot be learned from")
    return ImpedanceDataset.concat([from_recording(p, i, rate_hz) for i, p in enumerate(paths)])


def check(ds: ImpedanceDataset) -> None:
    """Refuse NaN/inf anywhere, naming the source file and the row."""
    if len(ds) == 0:
        raise DatasetError(f"{', '.join(ds.sources) or 'dataset'}: no samples")
    for name in ("features", "dp", "dv", "f_c", "f_coriolis", "k_true"):
        a = getattr(ds, name)
        bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
        if bad.size:
            row = int(bad[0])
            src = ds.sources[int(ds.demo[row])] if int(ds.demo[row]) < len(ds.sources) else "dataset"
            raise DatasetError(f"{src}: row {row} ({name}) is not finite: {a[row].tolist()}")


def save(ds: ImpedanceDataset, path: str | os.PathLike) -> Path:
    """Write ``ds`` to ``path`` (a compressed ``.npz``); the path written."""
    p = Path(path)
    np.savez_compressed(p, **{k: getattr(ds, k) for k in ("features", "dp", "dv", "f_c", "f_coriolis", "k_true",
                                                          "time", "demo")}, sources=np.array(ds.sources),
                        rate_hz=ds.rate_hz, r_ref=ds.r_ref)
    return p
