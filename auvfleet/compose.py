"""A docker-compose file for any scenario: one router, the world and one service per agent.

``auvfleet compose SCENARIO -o docker/compose.yaml`` writes what :func:`compose_yaml`
returns. Every service runs the same image (``docker/Dockerfile``, entrypoint
``auvfleet``) with the command of one process of ``auvfleet run`` (docs/guide.md,
"docker-compose"): ``router``, ``world`` and ``agent --id N``; the agents and the world
are Zenoh clients of the router, which they reach by its service name
(``tcp/router:PORT``) on the compose network.

Conventions
-----------
- The compose file lives in ``docker/`` of the repository and the build context is
  the repository root, ``..`` seen from there (keyword `context`). Compose resolves
  relative paths against the compose file's directory.
- A relative `scenario_path` is taken relative to the repository root (run
  ``auvfleet compose`` from there), so its bind-mount source is ``../<path>``; an
  absolute path is used unchanged. The file is mounted read-only at
  ``/scenarios/<file name>`` in the world and in every agent, so any scenario works,
  not only those baked into the image under ``/app/examples``. The mount uses the
  long syntax with ``create_host_path: false``: a missing file is an error instead
  of an empty directory that Docker creates in its place.
- Records go to the named volume ``auvfleet-runs`` mounted at ``/runs``; the world
  writes ``/runs/<name>/summary.json`` and ``events.jsonl`` and every process its own
  log beside them (``world.log``, ``agent-<id>.log``).
- The fleet name is the scenario's name, so two compose projects of the same
  scenario must not share a router (each project has its own network anyway).

Secure profile (``auvfleet compose SCENARIO --secure [usrpwd] -o docker/compose.secure.yaml``):
the credentials are written beside the compose file (``credentials/``, made by
:mod:`auvfleet.credentials` for the scenario's fleet), the router listens on
``tls/0.0.0.0:PORT`` (or ``tcp/`` for usrpwd) with the fleet's access-control list, and
every service mounts read-only only ``credentials/security.json``, the CA
(``ca.pem``, tls) and its own directory (``credentials/<identity>/``: its key and
certificate, or its password); the router also mounts ``credentials/hub/``. Each
process gets ``--secure /credentials``. Credentials directory and compose file are
the pair: regenerate both together. The files are the generating user's, private keys
0600: the containers run as uid 1000 (``auv``, :data:`IMAGE_UID`), so ``auvfleet compose
--secure`` run as root gives them to uid 1000 (readable by it and by no one else); run as
another user it says how to (``chown -R 1000:1000``, or ``podman unshare chown`` rootless).

Written anywhere with ``-o`` (issue 24): the build context and the scenario's bind source
are computed from the output file's folder (:func:`placement`), so the file works where
it is written, not only in ``docker/``.

The YAML text is written by a small emitter (:func:`dump_yaml`) so that the output
is the same byte for byte on every machine and PyYAML is not needed at run time.
"""

from __future__ import annotations

import re
from pathlib import Path, PurePosixPath
from typing import Any

from auvfleet.protocol.scenario import Scenario

__all__ = [
    "ComposeError",
    "RUNS_VOLUME",
    "SCENARIO_DIR",
    "CREDENTIALS_DIR",
    "compose_spec",
    "compose_yaml",
    "dump_yaml",
    "IMAGE_UID",
    "find_root",
    "placement",
]

#: Name of the docker volume that holds every run directory (mounted at /runs).
RUNS_VOLUME = "auvfleet-runs"
#: Where the scenario file is mounted inside the containers.
SCENARIO_DIR = "/scenarios"
#: Where the credentials are mounted inside the containers (secure profile).
CREDENTIALS_DIR = "/credentials"
_RUNS = "/runs"
_ENV = {"PYTHONUNBUFFERED": "1"}


class ComposeError(ValueError):
    """A compose file that cannot be written: says which argument was wrong and why."""


# --------------------------------------------------------------------------- #
# The compose document
# --------------------------------------------------------------------------- #


#: the user the image's processes run as (docker/Dockerfile: ``useradd --uid 1000 auv``)
IMAGE_UID = 1000


def find_root(cwd: Path | None = None) -> Path | None:
    """The repository root (the build context: it holds ``docker/Dockerfile``): ``cwd``, or this package's source tree."""
    for root in (Path(cwd or Path.cwd()), Path(__file__).resolve().parents[1]):
        if (root / "docker" / "Dockerfile").is_file():
            return root.resolve()
    return None


def placement(output: Path, scenario_path: Path, *, root: Path) -> tuple[str, Path]:
    """Where a compose file written to ``output`` finds its build context and its scenario (issue 24).

    Compose resolves every relative path from the compose file's own folder, so the
    context is the repository root seen from ``output``'s folder (``..`` from ``docker/``),
    and the scenario is named relative to the root when it is inside it (its bind source
    is then ``<context>/<path>``), else absolute. Returns ``(context, scenario_path)`` for
    :func:`compose_spec`.
    """
    import os

    folder = output.resolve().parent
    try:
        context = Path(os.path.relpath(root, folder)).as_posix()
    except ValueError:  # (another drive)
        context = root.as_posix()
    scn = scenario_path.resolve()
    try:
        inside = scn.relative_to(root)
    except ValueError:
        return context, scn
    return context, Path(inside.as_posix())


def _run_dir(scenario: Scenario, out_dir: str | None) -> str:
    return str(PurePosixPath(out_dir if out_dir is not None else f"{_RUNS}/{scenario.name}"))


def _check(*, scenario_path: Path, image: str, router_port: int, out_dir: str) -> None:
    if not isinstance(router_port, int) or isinstance(router_port, bool) or not 1 <= router_port <= 65535:
        raise ComposeError(f"router_port {router_port!r}: must be an integer port in 1..65535")
    if not image or any(c.isspace() for c in image):
        raise ComposeError(f"image {image!r}: must be a non-empty image reference without spaces")
    if not scenario_path.name:
        raise ComposeError(f"scenario_path {str(scenario_path)!r}: must name a file")
    out = PurePosixPath(out_dir)
    if not out.is_absolute() or ".." in out.parts or not (out == PurePosixPath(_RUNS) or PurePosixPath(_RUNS) in out.parents):
        raise ComposeError(
            f"out_dir {out_dir!r}: must be an absolute path inside the {_RUNS} volume "
            f"(anything else is lost with the container)"
        )


def compose_spec(
    scenario: Scenario,
    *,
    scenario_path: Path,
    image: str = "auvfleet:latest",
    router_port: int = 7447,
    out_dir: str | None = None,
    context: str | None = "..",
    secure: str | None = None,
    credentials: str = "credentials",
) -> dict[str, Any]:
    """The compose document for `scenario` as plain dicts and lists (what the YAML parses to).

    Parameters
    ----------
    scenario : Scenario
        A validated scenario; one ``agent-<id>`` service per agent, in scenario order.
    scenario_path : Path
        The scenario file on the host: relative to the repository root, or absolute.
    image : str
        Image that every service runs (and builds from ``docker/Dockerfile``).
    router_port : int
        TCP port the router listens on inside the compose network.
    out_dir : str, optional
        Run directory inside the containers; default ``/runs/<scenario name>``.
    context : str or None
        The repository root (build context) relative to the compose file's directory; None
        (an installed package, no repository): no ``build`` section, the image must exist.
    secure : {"tls", "usrpwd"} or None
        The secure profile (module docstring); None: plain tcp, no access control.
    credentials : str
        The credentials directory relative to the compose file's directory (secure).

    Returns
    -------
    dict
        Keys ``name``, ``services`` and ``volumes``.

    Raises
    ------
    ComposeError
        If the port, image, scenario path or run directory is unusable.
    """
    name = scenario.name
    scenario_path = Path(scenario_path)
    out_dir = _run_dir(scenario, out_dir)
    _check(scenario_path=scenario_path, image=image, router_port=router_port, out_dir=out_dir)
    fleet = scenario.fleet_name()
    if context is None and not scenario_path.is_absolute():
        raise ComposeError(f"scenario {scenario_path}: with no build context the scenario's path must be absolute")
    host = scenario_path.as_posix() if scenario_path.is_absolute() else f"{context.rstrip('/')}/{scenario_path.as_posix()}"
    in_image = f"{SCENARIO_DIR}/{scenario_path.name}"
    runs_mount = {"type": "volume", "source": "runs", "target": _RUNS}
    scenario_mount = {
        "type": "bind", "source": host, "target": in_image, "read_only": True,
        "bind": {"create_host_path": False},
    }
    if secure not in (None, "tls", "usrpwd"):
        raise ComposeError(f"secure {secure!r}: tls, usrpwd or None")
    proto = "tls" if secure == "tls" else "tcp"
    connect = ["--connect", f"{proto}/router:{router_port}", "--fleet", fleet]

    def credential_mounts(identity: str) -> list[dict[str, Any]]:
        """What one service sees of the credentials: the manifest, the CA, its own directory (read-only)."""
        if secure is None:
            return []
        names = ["security.json", *(["ca.pem"] if secure == "tls" else []), identity, *(["hub"] if identity == "router" else [])]
        return [{"type": "bind", "source": f"./{credentials}/{n}", "target": f"{CREDENTIALS_DIR}/{n}", "read_only": True,
                 "bind": {"create_host_path": False}} for n in names]

    secure_args = ["--secure", CREDENTIALS_DIR] if secure else []

    def service(command: list[str], *, mounts: list[dict[str, Any]] | None, depends: bool) -> dict[str, Any]:
        body: dict[str, Any] = {"image": image}
        if context is not None:  # (None: no repository here to build from; the image must exist)
            body["build"] = {"context": context, "dockerfile": "docker/Dockerfile"}
        body["command"] = command
        if depends:
            body["depends_on"] = ["router"]
        body["environment"] = dict(_ENV)
        if mounts:
            body["volumes"] = mounts
        body.update({"init": True, "restart": "no"})
        return body

    services: dict[str, Any] = {
        "router": service(["router", "--listen", f"{proto}/0.0.0.0:{router_port}", *secure_args],
                          mounts=credential_mounts("router") or None, depends=False),
        "world": service(
            ["world", in_image, *connect, "--out", out_dir, "--log-file", f"{out_dir}/world.log", *secure_args],
            mounts=[scenario_mount, runs_mount, *credential_mounts("world")], depends=True,
        ),
    }
    for agent_id in scenario.ids:
        services[f"agent-{agent_id}"] = service(
            ["agent", in_image, "--id", str(agent_id), *connect, "--log-file", f"{out_dir}/agent-{agent_id}.log",
             *secure_args],
            mounts=[scenario_mount, runs_mount, *credential_mounts(f"agent-{agent_id}")], depends=True,
        )
    return {
        "name": f"auvfleet-{name.lower()}",
        "services": services,
        "volumes": {"runs": {"name": RUNS_VOLUME}},
    }


def compose_yaml(
    scenario: Scenario,
    *,
    scenario_path: Path,
    image: str = "auvfleet:latest",
    router_port: int = 7447,
    out_dir: str | None = None,
    context: str | None = "..",
    secure: str | None = None,
    credentials: str = "credentials",
    file: str = "docker/compose.yaml",
    run_from: str = "the repository root",
) -> str:
    """The compose file for `scenario` as YAML text, with a header that says how to run it.

    Same parameters as :func:`compose_spec`, and ``file``: the compose file's path as
    the header's commands name it, from ``run_from`` (where they are run: the repository
    root by default); ``yaml.safe_load`` of the text (after the
    header comment) equals :func:`compose_spec` of the same arguments. The text is
    deterministic: the same arguments give the same bytes.
    """
    spec = compose_spec(
        scenario, scenario_path=scenario_path, image=image, router_port=router_port, out_dir=out_dir, context=context,
        secure=secure, credentials=credentials,
    )
    out = _run_dir(scenario, out_dir)
    src = Path(scenario_path).as_posix()
    src = src if src.isprintable() else repr(src)  # a comment line must stay one line
    header = [
        f"# Generated by `auvfleet compose {src}" + (f" --secure {secure} -o {file}" if secure else "")
        + "`: do not edit, regenerate.",
        f"# Scenario {scenario.name!s}: agents {scenario.ids} (leader {scenario.leader_id}), each its own container,",
        f"# plus the world simulator and a Zenoh router; the processes meet at "
        f"{'tls' if secure == 'tls' else 'tcp'}/router:{router_port}.",
        "#",
        (f"# Run from {run_from} (builds the image on first use):" if context is not None else
         f"# Run from {run_from}; the image {image} must exist (no repository to build it from here:"
         " docker build -f docker/Dockerfile -t auvfleet:latest . in a clone):"),
        f"#   docker compose -f {file} up --abort-on-container-exit",
        "# add --exit-code-from world to get the world's exit code (0 complete, 3 degraded, 4 aborted); but the first",
        "# container to exit stops them all: to fly on past a lost agent, `up -d` and wait for the world's exit code.",
        f"# The record is in the docker volume {RUNS_VOLUME} at {out}/ (summary.json, events.jsonl,",
        "# world.log, agent-<id>.log); copy it out with",
        f"#   docker compose -f {file} cp world:{out} runs/",
        f"# Remove the containers with `docker compose -f {file} down`.",
    ]
    if secure:
        header += [
            "#",
            f"# Secure profile ({secure}): the credentials are in ./{credentials}/ beside this file, made with it",
            "# (regenerate both together); each service mounts only its own key and the CA, the router",
            "# enforces the fleet's access control. The containers run as uid 1000: the files must be its.",
        ]
    else:
        header += [
            "#",
            f"# Plain profile: anyone who reaches port {router_port} can read and steer the fleet (no TLS, no",
            "# access control); `auvfleet compose --secure` writes the secure profile.",
        ]
    parts = ["\n".join(header), dump_yaml({"name": spec["name"]}).rstrip("\n")]
    services = [dump_yaml({k: v}, indent=2).rstrip("\n") for k, v in spec["services"].items()]
    parts.append("services:\n" + "\n\n".join(services))
    parts.append(dump_yaml({"volumes": spec["volumes"]}).rstrip("\n"))
    return "\n\n".join(parts) + "\n"


# --------------------------------------------------------------------------- #
# A small block-style YAML emitter
# --------------------------------------------------------------------------- #

# Plain (unquoted) scalars only where no YAML 1.1 or 1.2 parser can read anything but
# the string: a letter or "/" (or "./", "../", "-", "--" before a letter) first, a
# small character set, and not a word that reads as a boolean or null. ':' only in
# block context and never last (a flow sequence would take it for a mapping).
_PLAIN_FLOW = re.compile(r"(?:[A-Za-z/]|\.{1,2}/|--?[A-Za-z])[A-Za-z0-9_./@+=-]*\Z")
_PLAIN_BLOCK = re.compile(r"(?:[A-Za-z/]|\.{1,2}/|--?[A-Za-z])[A-Za-z0-9_./@+=:-]*(?<!:)\Z")
_RESERVED = frozenset("y n yes no true false on off null".split())


def _quote(text: str) -> str:
    """A double-quoted YAML scalar; everything but printable ASCII is escaped."""
    out = ['"']
    for ch in text:
        code = ord(ch)
        if ch in '"\\':
            out.append("\\" + ch)
        elif 0x20 <= code <= 0x7E:
            out.append(ch)
        elif code <= 0xFF:
            out.append(f"\\x{code:02x}")
        elif code <= 0xFFFF:
            out.append(f"\\u{code:04x}")
        else:
            out.append(f"\\U{code:08x}")
    out.append('"')
    return "".join(out)


def _string(text: str, *, flow: bool) -> str:
    plain = (_PLAIN_FLOW if flow else _PLAIN_BLOCK).match(text)
    return text if plain and text.lower() not in _RESERVED else _quote(text)


def _key(key: Any) -> str:
    if not isinstance(key, str):
        raise TypeError(f"mapping key {key!r}: only str keys are supported, not {type(key).__name__}")
    return _string(key, flow=True)


def _scalar(value: Any, *, flow: bool = False) -> str:
    if value is None:
        return "null"
    if value is True or value is False:
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return _string(value, flow=flow)
    raise TypeError(f"value {value!r}: only str, int, bool, None, dict and list are supported")


def _inline(value: Any) -> str | None:
    """The one-line form of `value`, or None if it needs a block."""
    if isinstance(value, dict):
        return "{}" if not value else None
    if isinstance(value, (list, tuple)):
        if all(not isinstance(v, (dict, list, tuple)) for v in value):
            return "[" + ", ".join(_scalar(v, flow=True) for v in value) + "]"
        return None
    return _scalar(value)


def _block(value: Any, indent: int) -> list[str]:
    pad = " " * indent
    lines: list[str] = []
    if isinstance(value, dict):
        for k, v in value.items():
            one = _inline(v)
            if one is not None:
                lines.append(f"{pad}{_key(k)}: {one}")
            else:
                lines.append(f"{pad}{_key(k)}:")
                lines.extend(_block(v, indent + 2))
    else:
        for v in value:
            one = _inline(v)
            if one is not None:
                lines.append(f"{pad}- {one}")
            else:
                sub = _block(v, indent + 2)
                sub[0] = f"{pad}- {sub[0][indent + 2:]}"
                lines.extend(sub)
    return lines


def dump_yaml(data: dict[str, Any], *, indent: int = 0) -> str:
    """Write `data` as block-style YAML that ``yaml.safe_load`` reads back equal.

    Mappings are blocks; lists of scalars are one-line flow sequences; a string is
    plain only when no YAML 1.1 or 1.2 parser can read it as anything else, and
    double-quoted otherwise (so ``"no"`` stays a string, not YAML 1.1's false, and
    ``"7447"`` is not an int). Tuples are written as lists.

    Parameters
    ----------
    data : dict
        Nested dicts (str keys), lists, str, int, bool and None.
    indent : int
        Spaces before every line (to place the text inside an enclosing mapping).

    Raises
    ------
    TypeError
        For a value or key of another type (floats included: none is needed here).
    """
    if not isinstance(data, dict):
        raise TypeError(f"top level must be a dict, not {type(data).__name__}")
    if not data:
        return " " * indent + "{}\n"
    return "\n".join(_block(data, indent)) + "\n"
