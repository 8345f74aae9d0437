"""``Record``: a run record (``summary.json``, built by world/record.py) with typed access, tables and files.

A :class:`Record` wraps the record's dict and never changes it: :meth:`Record.to_dict`
gives it back as ``summary.json`` holds it, and :meth:`Record.save` writes that file
(and the run's ``events.jsonl`` when the record came from :func:`auvfleet.simulate`).
The tables (:meth:`Record.stops`, :meth:`Record.to_xarray`) import pandas and xarray
when called, not before.

Units throughout: positions and distances in metres (m), times in seconds (s) of true
(world) time, velocities (controls ``u``, currents) in m/s.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

if TYPE_CHECKING:  # pragma: no cover
    import pandas
    import xarray

__all__ = ["AgentResult", "Record", "STOP_COLUMNS"]

#: the columns of :meth:`Record.stops`, in order
STOP_COLUMNS = ("agent", "k", "t", "x", "y", "waypoint_x", "waypoint_y", "drift_x", "drift_y", "u_x", "u_y",
                "status", "lost")

_SUMMARY = "summary.json"


@dataclass(frozen=True)
class AgentResult:
    """How one agent's mission went (the record's ``agents.<id>``, without its stops).

    Attributes
    ----------
    id : int
        The agent (the thesis's a_j).
    role : str
        ``"leader"`` or ``"follower"``.
    status : str
        ``arrived`` (flew its schedule, ended within eps of its target), ``missed``
        (ended farther), ``lost`` (ended alone), ``dead`` or ``incomplete``.
    final_error : float or None
        Distance from its last stop to its target, m.
    error_at_tN : float or None
        ``||x_N - x_target||`` at the last waypoint's stop k = N, m.
    reached : bool
        ``final_error <= epsilon``.
    lost_rounds : tuple of int
        The rounds k at which it heard no waypoint (lost its neighbours).
    max_u : float
        The largest ``||u||`` of its dives, m/s.
    n_stops : int
        Stops recorded (k = 0 included).
    fault : dict or None
        Why its process went (``kind``: killed, exited, lease, timeout, protocol, vanished).
    restarts : int
        Times its process came back and was re-admitted.
    start, target : tuple of float
        Its start and target positions, m.
    """

    id: int
    role: str
    status: str
    final_error: float | None
    error_at_tN: float | None
    reached: bool
    lost_rounds: tuple[int, ...]
    max_u: float
    n_stops: int
    fault: dict[str, Any] | None
    restarts: int
    start: tuple[float, float]
    target: tuple[float, float]


def _json_copy(record: Mapping[str, Any]) -> dict[str, Any]:
    """The record as ``summary.json`` holds it (lists, not tuples; plain floats), by the world's own encoder."""
    from auvfleet.world.events import json_default

    return json.loads(json.dumps(record, allow_nan=False, default=json_default))


class Record:
    """A run record with typed access. Build one with :func:`auvfleet.simulate` or :meth:`Record.load`.

    Parameters
    ----------
    record : mapping
        The record dict (what ``summary.json`` holds); copied, as JSON would.
    journal : list of dict, optional
        The world's journal of the run (what ``events.jsonl`` holds); :meth:`save`
        writes it too.
    """

    def __init__(self, record: Mapping[str, Any], *, journal: list[dict[str, Any]] | None = None,
                 _is_json: bool = False) -> None:
        if not isinstance(record, Mapping) or not isinstance(record.get("agents"), Mapping):
            raise ValueError(f"Record: not a run record (no 'agents' object): {str(record)[:80]!r}")
        self._data = dict(record) if _is_json else _json_copy(record)  # (a parsed summary.json: already JSON's)
        self._journal = journal

    # -- files -------------------------------------------------------------------
    @classmethod
    def load(cls, run_dir: str | Path) -> "Record":
        """The record of a run directory (``auvfleet run --out DIR``, or :meth:`save`): its summary.json.

        Raises
        ------
        FileNotFoundError
            ``run_dir/summary.json`` does not exist (``auvfleet record RUN_DIR`` rebuilds
            it from events.jsonl).
        ValueError
            summary.json is not JSON or not a run record; names the file.
        """
        path = Path(run_dir) / _SUMMARY
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: no such file (not a run directory, or `auvfleet record "
                                    f"{run_dir}` rebuilds it from events.jsonl)") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON: {exc}") from None
        try:
            return cls(data, _is_json=True)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def save(self, run_dir: str | Path) -> Path:
        """Write ``run_dir/summary.json`` (and ``events.jsonl`` when the journal is known); returns summary.json's path.

        The files are those ``auvfleet run`` writes for them (the same writer):
        :meth:`load` of the directory gives a record equal to this one.
        """
        from auvfleet.world.events import write_record

        return write_record(self._data, Path(run_dir), self._journal)

    def to_dict(self) -> dict[str, Any]:
        """A deep copy of the record's dict (summary.json's content)."""
        return copy.deepcopy(self._data)

    def comparable(self) -> dict[str, Any]:
        """The record without the fields that differ run to run (:func:`auvfleet.world.record.comparable`)."""
        from auvfleet.world.record import comparable

        return comparable(self._data)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Record) and other._data == self._data

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return (f"<Record {self.scenario} seed {self.seed} {self.strategy} {self.dissemination} "
                f"{self.transport}: {self.outcome}, {len(self.agents)} agents>")

    def __getitem__(self, key: str) -> Any:
        """The record's raw field ``key`` (``record["connectivity"]``), as summary.json holds it."""
        return self._data[key]

    # -- typed access ------------------------------------------------------------
    @property
    def outcome(self) -> str:
        """``complete``, ``degraded`` (an agent process died, froze or restarted) or ``aborted``."""
        return self._data["outcome"]

    @property
    def complete(self) -> bool:
        return bool(self._data.get("complete"))

    @property
    def aborted(self) -> str | None:
        """Why the run did not reach its end, or None."""
        return self._data.get("aborted")

    @property
    def scenario(self) -> str:
        """The scenario's name."""
        return self._data["scenario"]

    @property
    def seed(self) -> int | None:
        return self._data.get("seed")

    @property
    def strategy(self) -> str:
        """The leader's control law, ``h1`` or ``h2``."""
        return self._data["strategy"]

    @property
    def dissemination(self) -> str:
        return self._data["dissemination"]

    @property
    def transport(self) -> str:
        """``inproc`` or ``zenoh``."""
        return self._data.get("transport")

    @property
    def schedule(self) -> dict[str, Any]:
        """``t_eps`` (s, eq. 2.16), ``n_waypoints`` (N) and ``t_f`` (s, the final approach)."""
        return dict(self._data["schedule"])

    @property
    def mission(self) -> dict[str, Any]:
        """The plan: t0, t_target (s), epsilon (m), gamma and u_max (m/s), the leader, radio_range (m), t_end (s)."""
        return dict(self._data["mission"])

    @property
    def estimate(self) -> dict[str, Any]:
        """The leader's last disturbance estimate: ``mu`` (m/s), ``sigma`` ((m/s)^2), ``n_reports``, the errors
        ``e_mu``, ``e_sigma`` against ``true``, and ``history`` (one per stop)."""
        return copy.deepcopy(self._data["estimate"])

    @property
    def radio(self) -> dict[str, int]:
        """The relay's counters: ``frames_tx``, ``frames_rx``, ``dropped_range``, ``dropped_loss``, ..."""
        return dict(self._data["radio"])

    @property
    def agents(self) -> dict[int, AgentResult]:
        """Per agent id (int, in id order), how its mission went."""
        out = {}
        for key, a in sorted(self._data["agents"].items(), key=lambda kv: int(kv[0])):
            out[int(key)] = AgentResult(
                id=int(key), role=a["role"], status=a["status"], final_error=a.get("final_error"),
                error_at_tN=a.get("error_at_tN"), reached=bool(a.get("reached")),
                lost_rounds=tuple(a.get("lost_rounds") or ()), max_u=a.get("max_u", 0.0),
                n_stops=len(a.get("stops") or ()), fault=a.get("fault"), restarts=a.get("restarts") or 0,
                start=tuple(a.get("start") or (math.nan, math.nan)),
                target=tuple(a.get("target") or (math.nan, math.nan)),
            )
        return out

    # -- tables ------------------------------------------------------------------
    def _stop_rows(self) -> list[tuple[Any, ...]]:
        nan2 = (math.nan, math.nan)
        rows = []
        for key, a in sorted(self._data["agents"].items(), key=lambda kv: int(kv[0])):
            for s in a.get("stops") or ():
                x = s.get("x") or nan2
                w = s.get("waypoint") or nan2
                d = s.get("drift") or nan2
                u = s.get("u") or nan2
                rows.append((int(key), s["k"], s["t"], x[0], x[1], w[0], w[1], d[0], d[1], u[0], u[1],
                             a["status"], bool(s.get("lost"))))
        return rows

    def stops(self) -> "pandas.DataFrame":
        """Every agent's stops as a table: one row per agent and stop, in agent then k order.

        Columns (:data:`STOP_COLUMNS`):

        - ``agent`` (int): the agent's id; ``k`` (int): the round (stop k = 0 is the start);
        - ``t`` (s): the true time of the stop (its surfacing);
        - ``x``, ``y`` (m): the position fixed there, x_k;
        - ``waypoint_x``, ``waypoint_y`` (m): the waypoint W_k the dive aimed at (NaN at k = 0);
        - ``drift_x``, ``drift_y`` (m): x_k - W_k, the drift the current caused (NaN at k = 0);
        - ``u_x``, ``u_y`` (m/s): the control of the dive that ended at this stop (NaN at k = 0);
        - ``status`` (str): the agent's final status (arrived, missed, lost, dead, incomplete);
        - ``lost`` (bool): it heard no waypoint at this stop.
        """
        import pandas as pd

        return pd.DataFrame(self._stop_rows(), columns=list(STOP_COLUMNS))

    def to_xarray(self) -> "xarray.Dataset":
        """The stops as an :class:`xarray.Dataset` over dims ``agent`` x ``stop`` (k).

        Variables (units in each one's ``attrs["units"]``): ``t`` (s), ``x``, ``y``,
        ``waypoint_x``, ``waypoint_y``, ``drift_x``, ``drift_y`` (m), ``u_x``, ``u_y``
        (m/s), ``lost`` (bool); ``status`` over ``agent`` alone. An agent with fewer
        stops (lost, dead) has NaN (``lost``: False) at the stops it did not make.
        """
        import numpy as np
        import xarray as xr

        df = self.stops()
        agents = sorted(df["agent"].unique().tolist())
        ks = sorted(df["k"].unique().tolist())
        ai = {a: n for n, a in enumerate(agents)}
        ki = {k: n for n, k in enumerate(ks)}
        rows = df["agent"].map(ai).to_numpy()
        cols = df["k"].map(ki).to_numpy()
        units = {"t": "s", "x": "m", "y": "m", "waypoint_x": "m", "waypoint_y": "m", "drift_x": "m", "drift_y": "m",
                 "u_x": "m/s", "u_y": "m/s"}
        data: dict[str, Any] = {}
        for name, unit in units.items():
            grid = np.full((len(agents), len(ks)), np.nan)
            grid[rows, cols] = df[name].to_numpy(dtype=float)
            data[name] = (("agent", "stop"), grid, {"units": unit})
        lost = np.zeros((len(agents), len(ks)), dtype=bool)
        lost[rows, cols] = df["lost"].to_numpy(dtype=bool)
        data["lost"] = (("agent", "stop"), lost)
        status = {int(k): a["status"] for k, a in self._data["agents"].items()}
        data["status"] = (("agent",), np.array([status[a] for a in agents], dtype=object))
        return xr.Dataset(data, coords={"agent": agents, "stop": ks},
                          attrs={"scenario": self.scenario, "seed": self.seed if self.seed is not None else -1,
                                 "strategy": self.strategy, "dissemination": self.dissemination})
