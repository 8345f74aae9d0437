"""The scenario file: a TOML document validated by pydantic.

A scenario fixes the mission (t0, t_target, epsilon, gamma, u_max, the leader's
start and target), the formation (each agent's offset c_Lj from the leader, or an
absolute start), the current model, the radio, the clocks, the GPS and the vehicle
model. :func:`load_scenario` refuses an invalid file with :class:`ScenarioError`
naming the file, the field and the reason, before any process starts.

Conventions: agent ids are integers >= 1 (the thesis's a1..aM); the leader's
start is ``mission.start`` and a follower j starts at x_0^L + c_Lj and targets
x_target^L + c_Lj (section 3.2.1).
"""

from __future__ import annotations

import math
import sys
from collections import Counter
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .ocean import FieldOptions, Frame, FrameError, MissionTime, apply_frame

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "ScenarioError",
    "Clock",
    "Current",
    "AgentSpec",
    "Mission",
    "Radio",
    "RADIO_MODEL_FIELDS",
    "Comms",
    "Gps",
    "Vehicle",
    "Estimation",
    "Leadership",
    "Outage",
    "Scenario",
    "load_scenario",
    "parse_scenario",
    "STRATEGIES",
    "DISSEMINATIONS",
    "SHORT_NAMES",
]

STRATEGIES = ("h1", "h2")
DISSEMINATIONS = ("broadcast", "tree-bfs", "tree-mst")

#: short names of scenario fields (``auvfleet sweep --set epsilon=...``, :meth:`Scenario.with_overrides`)
#: and the dotted field each means
SHORT_NAMES: dict[str, str] = {
    "epsilon": "mission.epsilon",
    "gamma": "mission.gamma",
    "u_max": "mission.u_max",
    "t_target": "mission.t_target",
    "range": "radio.range",
    "loss": "radio.loss",
    "latency": "radio.latency",
    "listen_window": "comms.listen_window",
    "hold": "comms.hold",
}

Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec2 = tuple[Finite, Finite]


class ScenarioError(ValueError):
    """A scenario that cannot be run: says the file, the field and why."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Clock(_Model):
    """A vehicle clock (section 2.4): local = offset + (1 + skew) * true, plus tau per dive.

    ``tau`` (seconds) is added to the true length of every dive and ``tau_std`` draws
    an extra N(0, tau_std^2) per dive, keyed by (seed, agent, dive); tau > 0 is a lag
    (the vehicle surfaces late), tau < 0 a lead.
    """

    offset: Finite = 0.0
    skew: Annotated[float, Field(gt=-0.5, lt=0.5, allow_inf_nan=False)] = 0.0
    tau: Finite = 0.0
    tau_std: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0


class Current(FieldOptions, _Model):
    """The ocean current omega acting while submerged.

    ``none``: omega = 0. ``constant``: omega = mean. ``normal-per-dive``: omega is held
    constant over each dive and drawn from N(mean, cov) per agent per dive (docs/thesis-reading.md,
    note 7). ``field``: omega(x, t) read from a file (protocol/ocean.py, FieldOptions), with an
    optional residual N(mean, cov) per dive added on top.
    """

    model: Literal["none", "constant", "normal-per-dive", "field"] = "none"
    mean: Vec2 = (0.0, 0.0)
    cov: tuple[Vec2, Vec2] = ((0.0, 0.0), (0.0, 0.0))

    @model_validator(mode="after")
    def _check_cov(self) -> "Current":
        (a, b), (c, d) = self.cov
        if abs(b - c) > 1e-12 * max(1.0, abs(b), abs(c)):
            raise ValueError("cov must be symmetric")
        if a < 0 or d < 0 or a * d - b * c < -1e-12:
            raise ValueError("cov must be positive semi-definite")
        return self

    def known_moments(self) -> tuple[tuple[float, float], tuple[tuple[float, float], tuple[float, float]]]:
        """The true mean and covariance of omega under this model."""
        if self.model == "none":
            return (0.0, 0.0), ((0.0, 0.0), (0.0, 0.0))
        if self.model == "constant":
            return self.mean, ((0.0, 0.0), (0.0, 0.0))
        return self.mean, self.cov


class AgentSpec(_Model):
    """One AUV: its id, role, place in the formation and per-agent overrides."""

    id: Annotated[int, Field(ge=1, le=1_000_000)]
    role: Literal["leader", "follower"] = "follower"
    offset: Vec2 | None = Field(default=None, description="c_Lj, start relative to the leader")
    start: Vec2 | None = Field(default=None, description="absolute start (instead of offset)")
    clock: Clock = Clock()
    current: Current | None = None
    on_lost: Literal["continue", "stop"] | None = None

    @model_validator(mode="after")
    def _one_position(self) -> "AgentSpec":
        if self.offset is not None and self.start is not None:
            raise ValueError("give either offset or start, not both")
        return self


class Mission(MissionTime, _Model):
    """The leader's mission (sections 2.2-2.3): from ``start`` at t0 to ``target`` at t_target."""

    t0: Finite = 0.0
    t_target: Finite
    epsilon: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    gamma: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    u_max: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    start: Vec2 = (0.0, 0.0)
    target: Vec2

    @model_validator(mode="after")
    def _horizon(self) -> "Mission":
        if self.t_target <= self.t0:
            raise ValueError(f"t_target ({self.t_target}) must be after t0 ({self.t0})")
        return self


class Outage(_Model):
    """Agent ``agent``'s radio is out over true time [``from``, ``to``]: nothing it sends or should hear gets through."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, populate_by_name=True)

    agent: Annotated[int, Field(ge=1, le=1_000_000)]
    start: Finite = Field(alias="from")
    end: Finite = Field(alias="to")

    @model_validator(mode="after")
    def _interval(self) -> "Outage":
        if self.end < self.start:
            raise ValueError(f"outage of agent {self.agent}: to ({self.end:g}) is before from ({self.start:g})")
        return self

    def covers(self, agent: int, t: float) -> bool:
        return agent == self.agent and self.start <= t <= self.end


#: the fields of each fading radio model (``radio.model``), required ones first; disc has none
RADIO_MODEL_FIELDS: dict[str, tuple[str, ...]] = {
    "disc": (),
    "logistic": ("d50", "width"),
    "log-distance": ("tx_power_dbm", "pl0_db", "exponent", "sensitivity_dbm", "d0_m", "shadowing_db"),
}
_RADIO_OPTIONAL = {"d0_m": 1.0, "shadowing_db": 0.0}


class Radio(_Model):
    """The world's range-gated relay (in the spirit of MOOS-IvP uFldNodeComms).

    ``outages`` cut one agent's radio over a true-time interval (a partition the
    scenario drives): frames from or to it are dropped and counted in ``dropped_outage``.
    ``model`` says how delivery fades with distance d inside the hard cut-off ``range``
    (docs/radio.md): ``disc`` (the thesis's: always), ``logistic`` (d50, width, metres)
    or ``log-distance`` (tx_power_dbm, pl0_db at d0_m metres, exponent, shadowing_db,
    sensitivity_dbm); frames lost to it are counted in ``dropped_fading``.
    """

    range: Annotated[float, Field(gt=0)] = math.inf
    loss: Annotated[float, Field(ge=0, lt=1)] = 0.0
    latency: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    bitrate: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    max_frame_bytes: Annotated[int, Field(ge=0)] = 0
    min_interval: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    outages: list[Outage] = Field(default_factory=list)
    model: Literal["disc", "logistic", "log-distance"] = "disc"
    d50: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None  # m: p(d50) = 1/2
    width: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None  # m
    tx_power_dbm: Finite | None = None  # dBm
    pl0_db: Finite | None = None  # dB of path loss at d0_m
    d0_m: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None  # m (default 1)
    exponent: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None  # path-loss exponent n
    shadowing_db: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None  # dB, std (default 0)
    sensitivity_dbm: Finite | None = None  # dBm

    @model_validator(mode="after")
    def _model_fields(self) -> "Radio":
        mine = RADIO_MODEL_FIELDS[self.model]
        for name in sorted({f for fs in RADIO_MODEL_FIELDS.values() for f in fs} - set(mine)):
            if getattr(self, name) is not None:
                owner = next(m for m, fs in RADIO_MODEL_FIELDS.items() if name in fs)
                raise ValueError(f"radio.{name} is a field of model = '{owner}', not of model = '{self.model}'")
        missing = [f"radio.{f}" for f in mine if f not in _RADIO_OPTIONAL and getattr(self, f) is None]
        if missing:
            raise ValueError(f"radio.model = '{self.model}' needs {', '.join(missing)}")
        return self

    def fading_param(self, name: str) -> float:
        """A fading model's field, with its default (d0_m = 1 m, shadowing_db = 0 dB) when not given."""
        v = getattr(self, name)
        return _RADIO_OPTIONAL[name] if v is None else float(v)


class Comms(_Model):
    """How agents use the radio while surfaced (docs/architecture.md)."""

    listen_window: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 2.0
    hold: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    resend_interval: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 0.5
    report_history: Annotated[int, Field(ge=1, le=64)] = 4
    on_lost: Literal["continue", "stop"] = "continue"
    #: how disturbance reports reach the leader: "auto" = up the dissemination tree, or
    #: flooded towards the leader with broadcast; "tree" = up the BFS tree of the nominal
    #: graph even with broadcast waypoints (cheaper for large fleets: parents forward
    #: frames unopened); "flood" = flooded towards the leader (robust to broken links)
    report_routing: Literal["auto", "flood", "tree"] = "auto"
    #: the links a dissemination tree may use: "range" = any link of the formation graph at
    #: range r (the thesis's tree, eq. 3.15); "sure" = only links with |c_ij| + 2 eps <= r,
    #: which stay in range while every agent is within eps of its waypoint (refused when
    #: they do not connect the formation)
    tree_links: Literal["range", "sure"] = "range"


class Gps(_Model):
    noise_std: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    resync_clock: bool = True


class Vehicle(_Model):
    """Vehicle dynamics in the world: the integrator (eq. 2.1) or the unicycle (eqs. 1.14-1.19)."""

    model: Literal["integrator", "unicycle"] = "integrator"
    l: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1.0
    u1_max: Annotated[float, Field(gt=0)] | None = None
    u2_max: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1.0
    dt: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 0.05
    heading: Finite | None = None


class Estimation(_Model):
    """Disturbance-set estimation (chapter 4) and the adaptive-gamma option."""

    adaptive: bool = False
    confidence_k: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 2.0
    min_reports: Annotated[int, Field(ge=2)] = 10


class Leadership(_Model):
    """The formation survives its leader (issue 12): succession by rank. Off unless the section is given.

    A follower that heard no waypoint for ``takeover_rounds`` rounds running takes the
    next agent of ``succession`` after the leader it followed for its leader; when that
    is itself, it takes over. ``succession`` lists followers (the scenario's leader is
    rank 0, these ranks 1, 2, ...); by default, the followers by hop depth from the
    leader in the nominal graph, then by id (``agents.config.succession_order``).
    """

    takeover_rounds: Annotated[int, Field(ge=1, le=1000)] = 1
    succession: list[Annotated[int, Field(ge=1, le=1_000_000)]] | None = None


class Scenario(_Model):
    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_\-]+$")
    description: str = ""
    seed: int = 0
    strategy: Literal["h1", "h2"] = "h1"
    dissemination: Literal["broadcast", "tree-bfs", "tree-mst"] = "broadcast"
    mission: Mission
    current: Current = Current()
    radio: Radio = Radio()
    comms: Comms = Comms()
    gps: Gps = Gps()
    vehicle: Vehicle = Vehicle()
    estimation: Estimation = Estimation()
    leadership: Leadership | None = None
    frame: Frame | None = None
    agents: list[AgentSpec] = Field(default_factory=lambda: [AgentSpec(id=1, role="leader")], min_length=1)

    @field_validator("agents")
    @classmethod
    def _formation(cls, agents: list[AgentSpec]) -> list[AgentSpec]:
        counts = Counter(a.id for a in agents)
        dup = sorted(i for i, n in counts.items() if n > 1)
        if dup:
            raise ValueError(f"agent ids must be unique; repeated: {dup}")
        leaders = [a.id for a in agents if a.role == "leader"]
        if len(agents) == 1 and not leaders:
            leaders = [agents[0].id]
        if len(leaders) != 1:
            raise ValueError(f"exactly one agent must have role = 'leader'; found {leaders or 'none'}")
        for a in agents:
            if a.role == "follower" and a.offset is None and a.start is None:
                raise ValueError(f"agent {a.id}: a follower needs offset (c_Lj) or start")
        return agents

    @model_validator(mode="after")
    def _schedule(self) -> "Scenario":
        m = self.mission
        t_eps = m.epsilon / m.gamma
        horizon = m.t_target - m.t0
        if t_eps > horizon * (1 + 1e-9):
            raise ValueError(
                f"mission: t_eps = epsilon/gamma = {t_eps:g} s is longer than the mission "
                f"(t_target - t0 = {horizon:g} s): no waypoint; lower epsilon or raise gamma"
            )
        if self.comms.hold >= t_eps:
            raise ValueError(f"comms.hold ({self.comms.hold:g} s) must be shorter than t_eps = {t_eps:g} s")
        ids = set(self.ids)
        for o in self.radio.outages:
            if o.agent not in ids:
                raise ValueError(f"radio.outages: unknown agent {o.agent}; the formation has {sorted(ids)}")
        order = self.leadership.succession if self.leadership is not None else None
        if order is not None:
            dup = sorted(i for i, n in Counter(order).items() if n > 1)
            bad = sorted(set(order) - ids)
            if dup or bad or self.leader_id in order:
                raise ValueError(
                    f"leadership.succession lists followers once each: repeated {dup}, unknown {bad}"
                    + (f", the leader {self.leader_id} (it is rank 0)" if self.leader_id in order else "")
                )
        return self

    # -- derived quantities (no I/O) -------------------------------------------
    @property
    def ids(self) -> list[int]:
        return [a.id for a in self.agents]

    @property
    def leader_id(self) -> int:
        for a in self.agents:
            if a.role == "leader":
                return a.id
        return self.agents[0].id

    def agent(self, agent_id: int) -> AgentSpec:
        for a in self.agents:
            if a.id == agent_id:
                return a
        raise KeyError(f"unknown agent {agent_id}; scenario {self.name} has {self.ids}")

    def offsets(self) -> dict[int, tuple[float, float]]:
        """c_Lj of every agent, in the agents' order: one pass, where offset() per agent is O(M) each."""
        leader = self.leader_id
        return {a.id: self._offset_of(a, leader) for a in self.agents}

    def offset(self, agent_id: int) -> tuple[float, float]:
        """c_Lj: agent j's place relative to the leader (zero for the leader)."""
        return self._offset_of(self.agent(agent_id), self.leader_id)

    def _offset_of(self, a: AgentSpec, leader: int) -> tuple[float, float]:
        if a.id == leader:
            return (0.0, 0.0)
        if a.offset is not None:
            return a.offset
        assert a.start is not None
        ls = self.mission.start
        return (a.start[0] - ls[0], a.start[1] - ls[1])

    def start(self, agent_id: int) -> tuple[float, float]:
        c = self.offset(agent_id)
        s = self.mission.start
        return (s[0] + c[0], s[1] + c[1])

    def target(self, agent_id: int) -> tuple[float, float]:
        """x_target^j = x_target^L + c_Lj (section 3.2.1)."""
        c = self.offset(agent_id)
        t = self.mission.target
        return (t[0] + c[0], t[1] + c[1])

    def current_for(self, agent_id: int) -> Current:
        return self.agent(agent_id).current or self.current

    def on_lost_for(self, agent_id: int) -> str:
        return self.agent(agent_id).on_lost or self.comms.on_lost

    def fleet_name(self) -> str:
        return self.name

    def with_overrides(self, overrides: dict[str, Any]) -> "Scenario":
        """A new scenario with some fields changed, validated as a whole.

        Parameters
        ----------
        overrides : dict
            Dotted field names, as ``auvfleet sweep --set`` takes them, to values:
            ``{"mission.epsilon": 10, "radio.range": 120.0, "strategy": "h2"}``; the
            short names of :data:`SHORT_NAMES` (``"epsilon"``) mean their dotted field.

        Returns
        -------
        Scenario
            This scenario as given (its file's fields) with the overrides applied; this
            one is unchanged (scenarios are frozen).

        Raises
        ------
        ScenarioError
            Naming the field: an unknown one (``mission.epsilonn: Extra inputs are not
            permitted``), a value it refuses, or a path through a field that is not a table.
        """
        data = self.model_dump(by_alias=True, exclude_unset=True)
        for name, value in overrides.items():
            set_dotted(data, SHORT_NAMES.get(name, name), value)
        return parse_scenario(data, source=f"{self.name} with overrides {sorted(overrides)}")

    def to_toml(self) -> str:
        """This scenario as TOML text that :func:`load_scenario` reads back to an equal scenario.

        The fields given (a file's, a dict's, overrides), not the defaults filled in.
        """
        import tomli_w

        return tomli_w.dumps(self.model_dump(by_alias=True, exclude_unset=True, exclude_none=True))


def _format_error(source: str, exc: ValidationError) -> str:
    lines = [f"{source}: invalid scenario"]
    for err in exc.errors():
        loc = ".".join(str(p) for p in err.get("loc", ())) or "<root>"
        lines.append(f"  {loc}: {err.get('msg')}")
    return "\n".join(lines)


def parse_scenario(data: dict[str, Any], *, source: str = "<scenario>") -> Scenario:
    """Validate a scenario given as a dict (e.g. parsed TOML)."""
    try:
        return Scenario.model_validate(apply_frame(data))
    except FrameError as exc:
        raise ScenarioError(f"{source}: invalid scenario\n  {exc}") from None
    except ValidationError as exc:
        raise ScenarioError(_format_error(source, exc)) from None


#: scenarios parsed ahead (:func:`preload_scenario`), by (path as given, file text)
_PRELOADED: dict[tuple[str, str], Scenario] = {}


def preload_scenario(path: str | Path) -> Scenario:
    """Parse a scenario file now, so that :func:`load_scenario` of the same text is free.

    The agents' zygote (``auvfleet.zygote``) calls it before forking: 100 agents would
    otherwise each parse and validate the same 100-agent file (7 ms a process, 13 ms at
    200 agents). A later :func:`load_scenario` returns the preloaded model only when the
    file's text is still the same, byte for byte; nothing else ever fills this cache.
    """
    p = Path(path)
    scenario = load_scenario(p)
    _PRELOADED[(str(p), p.read_text(encoding="utf-8"))] = scenario
    return scenario


def load_scenario(path: str | Path, *, overrides: dict[str, Any] | None = None) -> Scenario:
    """Read and validate a TOML scenario file.

    ``overrides`` maps dotted field names (``"mission.epsilon"``) to values and is
    applied before validation (used by ``auvfleet sweep --set``).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read scenario: {exc.strerror or exc}") from None
    if not overrides and (hit := _PRELOADED.get((str(p), text))) is not None:
        return hit
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML: {exc}") from None
    for dotted, value in (overrides or {}).items():
        set_dotted(data, dotted, value)
    return _field_path(parse_scenario(data, source=str(p)), p)


def _field_path(scenario: Scenario, path: Path) -> Scenario:
    """A current field's ``file`` made absolute, relative to the scenario file (protocol/ocean.py)."""
    c = scenario.current
    if c.model != "field" or c.file is None or Path(c.file).is_absolute():
        return scenario
    full = str((path.parent / c.file).resolve())
    return scenario.model_copy(update={"current": c.model_copy(update={"file": full})})


def set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``data["a"]["b"] = value`` for ``dotted = "a.b"``, creating tables as needed."""
    parts = dotted.split(".")
    node = data
    for part in parts[:-1]:
        nxt = node.setdefault(part, {})
        if not isinstance(nxt, dict):
            raise ScenarioError(f"cannot set {dotted}: {part} is not a table")
        node = nxt
    node[parts[-1]] = value
