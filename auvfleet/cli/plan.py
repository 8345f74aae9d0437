"""``auvfleet plan``: the schedule, the formation and the thesis's bounds for a scenario, before any run."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Optional

import typer
from rich.markup import escape
from rich.table import Table

from auvfleet.protocol.scenario import Scenario

from .common import _fmt, _load, _val, app, console, out, Strategy
from .common import _scenario_arg, SCENARIO_HELP


@app.command()
def plan(
    scenario: Path = typer.Argument(..., help=SCENARIO_HELP, callback=_scenario_arg),
    as_json: bool = typer.Option(False, "--json", help="print JSON"),
    strategy: Optional[Strategy] = typer.Option(
        None, help="the leader's control law whose reachability condition is checked: 2 for h1, 3 for h2 "
        "(default: the scenario's)",
    ),
) -> None:
    """Schedule, reachability conditions 1-3, eps bounds, connectivity, gamma^k; no simulation."""
    scn = _load(scenario)
    from auvfleet.plan import plan_scenario

    try:
        p = plan_scenario(scn, strategy=_val(strategy))
    except ValueError as exc:
        console.print(f"[red]error:[/red] {escape(str(scenario))}: {escape(str(exc))}")
        raise typer.Exit(2) from None
    if as_json:
        print(json.dumps(p, indent=1))
    else:
        _print_plan(p, scn)
    if p["errors"]:
        for e in p["errors"]:
            console.print(f"[red]error:[/red] {escape(str(e))}")
        raise typer.Exit(2)


def _print_plan(p: dict[str, Any], scn: Scenario) -> None:
    s = p["schedule"]
    m = scn.mission
    out.print(f"[bold]{escape(str(scn.name))}[/bold]: {escape(str(scn.description))}", highlight=False)
    out.print(
        f"schedule: t_eps = eps/gamma = {m.epsilon:g}/{m.gamma:g} = {s['t_eps']:.4g} s, "
        f"N = {s['n_waypoints']} waypoints, t_N = {p['t_n']:.4g} s, t_f = {s['t_f']:.4g} s", highlight=False,
    )
    r = p["reachability"]
    t = Table(title=f"reachability (u_max = {r['u_max']:g} m/s)")
    for col in ("condition", "requires m/s", "holds"):
        t.add_column(col)
    t.add_row("1: ||x_T - x_0|| / (t_T - t_0)   (eq. 2.11)", f"{r['u_required']:.4g}", str(r["condition1"]))
    t.add_row(f"2: h1, + gamma H_(N-1) = {r['harmonic_n_minus_1']:.4g}   (eq. 2.32)", f"{r['h1_bound']:.4g}", str(r["condition2"]))
    t.add_row("3: h2, + gamma   (eq. 2.39)", f"{r['h2_bound']:.4g}", str(r["condition3"]))
    out.print(t)
    f = p.get("formation")
    if f:
        out.print(f"formation graph at r = {f['radio_range']:g} m: edges {escape(str(f['edges']))}", highlight=False)
        out.print("Laplacian L = D - A (eq. 3.2):", highlight=False)
        for row in f["laplacian"]:
            out.print("  " + " ".join(f"{v:3d}" for v in row), highlight=False)
        ev = ", ".join(f"{v:.4g}" for v in f["laplacian_eigenvalues"])
        out.print(f"eigenvalues {ev}: {f['components']} connected component(s)", highlight=False)
        cb, rb = f.get("collision_bound"), f.get("range_bound")
        out.print(
            f"collision bound (eq. 3.18): eps < {_fmt(cb, 4)}   range bound (eq. 3.19): eps <= {_fmt(rb, 4)}   "
            f"(eps = {m.epsilon:g})", highlight=False,
        )
        for kind, tree in p.get("trees", {}).items():
            if tree.get("error"):
                out.print(f"tree-{kind}: cannot be built: {escape(str(tree['error']))}", highlight=False)
                continue
            out.print(
                f"tree-{kind}: {len(tree['links'])} links, {len(tree['unsure_links'])} longer than r - 2 eps "
                f"(may break)", highlight=False,
            )
    if p.get("radio"):
        _print_radio(p["radio"], m.epsilon)
    g = p.get("gamma_table")
    if g:
        t = Table(title=escape(f"disturbance bounds for the scenario's current (gamma = {m.gamma:g}: "
                               f"P[|w| <= gamma] = {p['p_within_gamma']:.4f})"))
        for col in ("k", "P[w in E(mu, k^2 Sigma)]", "gamma^k = max |w| on it", "P[|w| <= gamma^k]"):
            t.add_column(escape(col))
        for row in g:
            t.add_row(f"{row['k']:g}", f"{row['confidence']:.4f}", f"{row['gamma']:.4f}", f"{row['p_disc']:.4f}")
        out.print(t)
    fld = p.get("field")
    if fld:
        out.print(
            f"current field {fld['source']}: over the mission's box and time ({fld['nodes']} grid values, "
            f"{fld['missing']} missing): |w| max {fld['max']:.4g} m/s, 95th percentile {fld['p95']:.4g} m/s, mean "
            f"{fld['mean']:.4g} m/s; gamma = {fld['gamma']:g}: |w| <= gamma {'holds' if fld['holds'] else 'does NOT hold'}",
            highlight=False,
        )
    for w in p["warnings"]:
        out.print(f"[yellow]warning:[/yellow] {escape(str(w))}", highlight=False)


def _print_radio(r: dict[str, Any], eps: float) -> None:
    """Each formation link's delivery probability and one round's, at |c_ij| and at |c_ij| + 2 eps (auvfleet.radio_plan)."""
    rng = "inf" if r["range"] is None else f"{r['range']:g} m"
    out.print(f"radio: model {r['model']}, range {rng}, loss {r['loss']:g}; one frame delivered with probability "
              f"(at |c_ij| / at |c_ij| + 2 eps = +{2 * eps:g} m):", highlight=False)
    links = r["links"]
    for lk in links[:12]:
        a, b = lk["link"]
        out.print(f"  link {a}-{b}  {lk['length']:.4g} m: {lk['p_nominal']:.4f} / {lk['p_stretched']:.4f}", highlight=False)
    if len(links) > 12:
        out.print(f"  ... {len(links) - 12} more links (--json)", highlight=False)
    out.print(f"one round's waypoint reaches every agent ({r['transmissions']} transmission(s) per sender; "
              f"over all {r['n_rounds']} rounds, as independent rounds):", highlight=False)
    for name, row in r["rounds"].items():
        if row["p_nominal"] is None:
            out.print(f"  {name:10s} {row['method_nominal']}", highlight=False)
            continue
        parts = []
        for case in ("nominal", "stretched"):
            se = row[f"stderr_{case}"]
            parts.append(f"{row[f'p_{case}']:.4f}" + (f" +- {se:.4f}" if se else ""))
        out.print(f"  {name:10s} {parts[0]} / {parts[1]}   all rounds {row['p_all_rounds_nominal']:.4g} / "
                  f"{row['p_all_rounds_stretched']:.4g}   by {row['method_nominal']}", highlight=False)
