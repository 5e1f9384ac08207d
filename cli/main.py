"""The ``hierltl`` command line: parse options, call one library function, render.

Exit codes: 0 success; 1 the problem has no solution (unsatisfiable formula,
no route, no controller, a failed check); 2 bad input (file, YAML, schema,
formula, options). Errors are one line on stderr; ``--debug`` shows the
traceback.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from hierlt.errors import HierltError, InputError, SynthesisFailed, VerificationFailed

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Provably correct controllers for nonlinear systems under LTL "
                       "specifications (plan -> route -> synthesize -> simulate).")
out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)

ProblemArg = Annotated[Path, typer.Argument(help="The YAML problem file.", show_default=False)]
OutOpt = Annotated[Path | None, typer.Option("--out", "-o", help="Output folder "
                                             "(default runs/<name>/).", show_default=False)]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout.")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Rerun the stage even if its "
                                        "artifact is fresh.")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="Print only errors (and --json).")]
DebugOpt = Annotated[bool, typer.Option("--debug", help="Show tracebacks.")]


def _version(value: bool) -> None:
    if value:
        from hierlt import __version__
        from hierlt.ltl import available_backends

        out.print(f"hierltl {__version__} (LTL backends: {', '.join(available_backends())})")
        raise typer.Exit()


@app.callback()
def _main(version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                                help="Print the version and exit.")] = False,
          ) -> None:
    """Provably correct controllers for nonlinear systems under LTL specifications."""


@contextmanager
def _guard(debug: bool) -> Iterator[None]:
    """Turn the library's errors into one line on stderr and an exit code."""
    try:
        yield
    except HierltError as e:
        if debug or os.environ.get("HIERLTL_DEBUG"):
            raise
        # The message is plain text: "[lo, hi]" or "[/x]" must not be read as markup.
        err.print(f"[bold red]error:[/] {_esc(str(e))}", markup=True, highlight=False)
        raise typer.Exit(e.exit_code) from None
    except OSError as e:
        # e.g. an --out folder that is a file or not writable: bad input, not a crash.
        if debug or os.environ.get("HIERLTL_DEBUG"):
            raise
        where = f"{e.filename}: " if e.filename else ""
        err.print(f"[bold red]error:[/] {_esc(where + (e.strerror or str(e)))}", markup=True,
                  highlight=False)
        raise typer.Exit(2) from None
    except KeyboardInterrupt:
        err.print("interrupted")
        raise typer.Exit(130) from None


def _esc(text: str) -> str:
    """Escape rich markup in plain text (file names, messages, formulas)."""
    from rich.markup import escape

    return escape(str(text))


def _run(problem_file: Path, out_dir: Path | None, force: bool, quiet: bool, as_json: bool):
    from hierlt.pipeline import Run
    from hierlt.problem import load_problem

    problem = load_problem(problem_file)
    talk = not (quiet or as_json)
    return Run(problem, out_dir, force=force,
               notify=(lambda m: err.print(f"[dim]{_esc(m)}[/]")) if talk else None)


def _emit(data: Any) -> None:
    sys.stdout.write(json.dumps(data, indent=2, default=_jsonable) + "\n")


def _jsonable(v: Any) -> Any:
    import numpy as np

    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return str(v)


@app.command()
def check(problem: ProblemArg, as_json: JsonOpt = False, debug: DebugOpt = False) -> None:
    """Validate a problem file and summarize it."""
    with _guard(debug):
        from hierlt.dynamics import Dynamics
        from hierlt.problem import load_problem

        p = load_problem(problem)
        dyn = Dynamics.from_expressions(p.state_names, p.input_names, p.disturbance_names,
                                        dict(p.dynamics))
        sparsity = dyn.sparsity()
        ws = p.workspace
        summary = {
            "name": p.name, "state": {s.name: [s.lo, s.hi] for s in p.state},
            "periodic": [s.name for s in p.state if s.periodic],
            "grid": list(ws.cells), "dims": list(ws.dims), "obstacles": len(ws.obstacles),
            "free_cells": int(ws.free_mask().sum()),
            "regions": {n: list(c) for n, c in ws.regions},
            "inputs": len(p.input_values), "input_names": list(p.input_names),
            "disturbance": {n: [lo, hi] for n, lo, hi in p.disturbance},
            "tau": p.tau, "formula": p.spec.formula, "start": p.spec.start,
            "jacobian_sparsity": {
                "columns": list(p.state_names) + list(p.disturbance_names),
                "rows": {s: "".join("x" if b else "." for b in row)
                         for s, row in zip(p.state_names, sparsity, strict=True)}},
        }
        if as_json:
            _emit(summary)
            return
        out.print(f"[bold]{_esc(p.name)}[/]: {_esc(str(problem))} is valid")
        state = ", ".join(f"{s.name} in [{s.lo:g}, {s.hi:g}]" + (" (periodic)" if s.periodic else "")
                          for s in p.state)
        out.print(f"  state     {state}")
        out.print(f"  grid      {' x '.join(map(str, ws.cells))} over {', '.join(ws.dims)}: "
                  f"{len(ws.obstacles)} obstacles, {summary['free_cells']} free cells")
        out.print(f"  regions   {', '.join(f'{n} {list(c)}' for n, c in ws.regions)}")
        out.print(f"  inputs    {len(p.input_values)} = " +
                  " x ".join(f"{n}({len(v)})" for n, v in p.inputs))
        out.print(f"  formula   {_esc(p.spec.formula)}   (start {p.spec.start})")
        table = Table(title="Jacobian sparsity of f (x = structurally nonzero)", box=None)
        table.add_column("")
        for c in summary["jacobian_sparsity"]["columns"]:
            table.add_column(c, justify="center")
        for s, row in zip(p.state_names, sparsity, strict=True):
            table.add_row(f"d{s}/", *("x" if b else "." for b in row))
        out.print(table)


@app.command()
def ltl2ba(
    formulas: Annotated[list[str], typer.Argument(help="LTL formulas (Spot syntax).")],
    fmt: Annotated[str, typer.Option("--format", help="hoa or dot.")] = "hoa",
    backend: Annotated[str, typer.Option(help="auto, spot or builtin.")] = "auto",
    debug: DebugOpt = False,
) -> None:
    """Translate LTL formulas to state-based Büchi automata (HOA v1 or dot)."""
    with _guard(debug):
        from hierlt.ltl import check_backend, translate

        if fmt not in ("hoa", "dot"):
            raise InputError(f"--format must be hoa or dot, got {fmt!r}")
        check_backend(backend, "--backend")
        for f in formulas:
            aut = translate(f, backend=backend)
            sys.stdout.write((aut.to_hoa(name=f) if fmt == "hoa" else aut.to_dot()).rstrip()
                             + "\n")


@app.command()
def plan(problem: ProblemArg, out_dir: OutOpt = None, backend: Annotated[
        str | None, typer.Option(help="auto, spot or builtin (default spec.backend).")] = None,
         force: ForceOpt = False, as_json: JsonOpt = False, quiet: QuietOpt = False,
         debug: DebugOpt = False) -> None:
    """Layer 1: the optimal accepting lasso of the RoI system (plan.h5)."""
    with _guard(debug):
        if backend is not None:
            from hierlt.ltl import check_backend
            check_backend(backend, "--backend")
        run = _run(problem, out_dir, force, quiet, as_json)
        res = run.plan(backend=backend, force=force or backend is not None)
        p = res.plan
        data = {"prefix": list(p.prefix), "suffix": list(p.suffix), "cost": p.cost,
                "pairs": [list(x) for x in p.pairs], "backend": res.backend,
                "automaton_states": res.automaton_states,
                "product_states": p.product_states, "file": str(run.path("plan"))}
        if as_json:
            _emit(data)
        elif not quiet:
            out.print(f"plan  {' '.join(p.prefix)} ({' '.join(p.suffix)})^ω   cost {p.cost:g} "
                      f"(prefix {p.prefix_cost:g} + β·suffix {p.suffix_cost:g})")
            out.print(f"pairs {', '.join(f'{a}->{b}' for a, b in p.pairs)}")
            out.print(f"[dim]{res.backend} automaton: {res.automaton_states} states; product: "
                      f"{p.product_states} states; {res.seconds * 1e3:.1f} ms[/]")


@app.command()
def route(problem: ProblemArg, out_dir: OutOpt = None, force: ForceOpt = False,
          as_json: JsonOpt = False, quiet: QuietOpt = False, debug: DebugOpt = False) -> None:
    """Layer 2: a shortest obstacle-free cell route per pair of the plan (route.h5)."""
    with _guard(debug):
        run = _run(problem, out_dir, force, quiet, as_json)
        rs = run.route(force=force)
        if as_json:
            _emit({"routes": {k: v.tolist() for k, v in rs.routes.items()},
                   "file": str(run.path("route"))})
        elif not quiet:
            for name, cells in rs.routes.items():
                out.print(f"{name:>10}  {len(cells) - 1:3d} steps  "
                          + " ".join(f"({','.join(map(str, c))})" for c in cells.tolist()))


@app.command()
def reach(
    problem: ProblemArg,
    box: Annotated[str, typer.Option(help="State box, e.g. 'x=5:6.65,y=3.3:5,theta=0:1.57'.")],
    input_: Annotated[str, typer.Option("--input", help="Input, e.g. 'v=0.5,omega=0.15'.")],
    substeps: Annotated[int | None, typer.Option(help="Sub-steps of [0, tau].")] = None,
    global_bounds: Annotated[bool, typer.Option("--global-bounds", help="Jacobian bounds over "
                                                "the whole state space.")] = False,
    as_json: JsonOpt = False, debug: DebugOpt = False,
) -> None:
    """Over-approximate the states reachable at time tau from a box (Theorem 1)."""
    with _guard(debug):
        import dataclasses

        from hierlt.problem import load_problem
        from hierlt.synth import make_reach

        p = load_problem(problem)
        lo, hi = _parse_box(box, p.state_names)
        u = _parse_values(input_, p.input_names, "--input")
        syn = dataclasses.replace(p.synthesis, global_bounds=global_bounds,
                                  substeps=substeps if substeps is not None else
                                  p.synthesis.substeps)
        if substeps is not None and substeps < 1:
            raise InputError("--substeps must be >= 1")
        rs = make_reach(dataclasses.replace(p, synthesis=syn))
        rlo, rhi = rs.reach(lo[None], hi[None], u[None])
        if as_json:
            _emit({"lower": rlo[0].tolist(), "upper": rhi[0].tolist()})
            return
        for name, a, b in zip(p.state_names, rlo[0], rhi[0], strict=True):
            out.print(f"{name:>8} in [{a:.9g}, {b:.9g}]   width {b - a:.6g}")


def _parse_values(text: str, names: tuple[str, ...], what: str):
    import numpy as np

    vals: dict[str, float] = {}
    for part in filter(None, (s.strip() for s in text.split(","))):
        key, sep, value = part.partition("=")
        key = key.strip()
        if not sep or key not in names:
            raise InputError(f"{what}: expected name=value with names {', '.join(names)}, "
                             f"got {part!r}")
        try:
            vals[key] = float(value)
        except ValueError:
            raise InputError(f"{what}: {key}: {value!r} is not a number") from None
    missing = [n for n in names if n not in vals]
    if missing:
        raise InputError(f"{what}: missing {', '.join(missing)}")
    return np.array([vals[n] for n in names])


def _parse_box(text: str, names: tuple[str, ...]):
    import numpy as np

    lo: dict[str, float] = {}
    hi: dict[str, float] = {}
    for part in filter(None, (s.strip() for s in text.split(","))):
        key, sep, rng = part.partition("=")
        key = key.strip()
        a, colon, b = rng.partition(":")
        if not sep or key not in names or not colon:
            raise InputError(f"--box: expected name=lo:hi with names {', '.join(names)}, "
                             f"got {part!r}")
        try:
            lo[key], hi[key] = float(a), float(b)
        except ValueError:
            raise InputError(f"--box: {key}: {rng!r} is not lo:hi") from None
        if lo[key] > hi[key]:
            raise InputError(f"--box: {key}: lo > hi")
    missing = [n for n in names if n not in lo]
    if missing:
        raise InputError(f"--box: missing {', '.join(missing)}")
    return np.array([lo[n] for n in names]), np.array([hi[n] for n in names])


def _progress_display(quiet: bool) -> tuple[Any, Callable[..., None] | None]:
    if quiet or not err.is_terminal and not os.environ.get("HIERLTL_PROGRESS"):
        return None, None
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                   TimeElapsedColumn(), console=err, transient=False)
    tasks: dict[str, Any] = {}

    def update(name: str, p: Any) -> None:
        if name not in tasks:
            tasks[name] = bar.add_task(f"{name:>10}", total=p.steps, info="")
        share = p.valid / max(p.symbols, 1)
        bar.update(tasks[name], completed=p.steps - p.step,
                   info=f"it {p.iteration:3d}  step {p.step:2d}/{p.steps}  {p.symbols:7d} symbols  "
                        f"{share:5.1%} valid")

    return bar, update


def _synth_table(res: Any) -> Table:
    t = Table(title="Layer 3: abstraction refinement", box=None)
    for col in ("route", "status", "iterations", "symbols", "valid", "reach pairs", "seconds",
                "certificate"):
        t.add_column(col, justify="right" if col not in ("route", "status") else "left")
    for name, r in res.routes.items():
        cert = res.certificates.get(name)
        t.add_row(name, r.status, str(r.iterations), f"{r.symbols:,}", f"{r.valid_symbols:,}",
                  f"{r.reach_pairs:,}", f"{r.seconds:.1f}",
                  "ok" if cert and cert.ok else ("FAILED" if cert else "-"))
    return t


def _synth_json(res: Any, path: Path) -> dict[str, Any]:
    return {"success": res.success, "seconds": res.seconds, "file": str(path),
            "routes": {name: {"success": r.success, "status": r.status, "message": r.message,
                              "iterations": r.iterations, "symbols": r.symbols,
                              "valid_symbols": r.valid_symbols, "reach_pairs": r.reach_pairs,
                              "seconds": r.seconds, "cells": r.route.tolist(),
                              "empty_steps": list(r.empty_steps),
                              "certificate": (res.certificates[name].ok
                                              if name in res.certificates else None)}
                       for name, r in res.routes.items()}}


def _raise_if_failed(res: Any) -> None:
    bad = [(n, r) for n, r in res.routes.items() if not r.success]
    if bad:
        n, r = bad[0]
        cells = ", ".join(str(list(map(int, r.route[k]))) for k in r.empty_steps) or "none"
        raise SynthesisFailed(f"no controller for route {n}: {r.message}; cells where V stayed "
                              f"empty: {cells}. Try a larger synthesis.max_iterations or "
                              f"--time-limit, a finer synthesis.initial_split, or another tau")
    for n, c in res.certificates.items():
        if not c.ok:
            raise VerificationFailed(f"certificate failed for route {n}: {c.message}")


@app.command()
def synthesize(
    problem: ProblemArg, out_dir: OutOpt = None, force: ForceOpt = False,
    jobs: Annotated[int | None, typer.Option("--jobs", "-j", help="Parallel processes "
                                             "(default: number of cores).")] = None,
    time_limit: Annotated[float | None, typer.Option(help="Seconds for the whole "
                                                      "synthesis.")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue from the checkpoints "
                                         "of an interrupted run.")] = False,
    checkpoint_every: Annotated[float, typer.Option(help="Seconds between checkpoints of a "
                                                    "running route.")] = 30.0,
    as_json: JsonOpt = False, quiet: QuietOpt = False, debug: DebugOpt = False,
) -> None:
    """Layer 3: abstraction refinement per route, then the certificate (synth.h5).

    Every route is checkpointed as soon as it is done; --resume picks up an
    interrupted run (even one killed with kill -9) where it stopped.
    """
    with _guard(debug):
        if jobs is not None and jobs < 1:
            raise InputError("--jobs must be >= 1")
        if time_limit is not None and time_limit <= 0:
            raise InputError("--time-limit must be > 0")
        run = _run(problem, out_dir, force, quiet, as_json)
        bar, update = _progress_display(quiet or as_json)
        if checkpoint_every <= 0:
            raise InputError("--checkpoint-every must be > 0")
        kw = {"force": force or resume, "jobs": jobs, "time_limit": time_limit,
              "resume": resume, "checkpoint_every": checkpoint_every}
        if bar is not None:
            with bar:
                res = run.synthesize(progress=update, **kw)
        else:
            res = run.synthesize(**kw)
        if as_json:
            _emit(_synth_json(res, run.path("synth")))
        elif not quiet:
            out.print(_synth_table(res))
            out.print(f"[dim]{res.seconds:.1f} s in all; wrote {run.path('synth')}[/]")
        _raise_if_failed(res)


@app.command()
def verify(problem: ProblemArg, out_dir: OutOpt = None, as_json: JsonOpt = False,
           quiet: QuietOpt = False, debug: DebugOpt = False) -> None:
    """Re-check every controller in synth.h5 with fresh reach computations."""
    with _guard(debug):
        run = _run(problem, out_dir, False, quiet, as_json)
        certs = run.verify()
        if as_json:
            _emit({name: {"ok": c.ok, "checked": c.checked, "message": c.message}
                   for name, c in certs.items()})
        elif not quiet:
            for name, c in certs.items():
                mark = "[green]ok[/]" if c.ok else "[red]FAILED[/]"
                out.print(f"{name:>10}  {mark}  {_esc(c.message)}")
        bad = [n for n, c in certs.items() if not c.ok]
        if bad:
            raise VerificationFailed(f"route {bad[0]}: {certs[bad[0]].message}")


def _parse_state(text: str, names: tuple[str, ...]):
    return _parse_values(text, names, "--initial")


@app.command()
def simulate(
    problem: ProblemArg, out_dir: OutOpt = None, force: ForceOpt = False,
    runs: Annotated[int | None, typer.Option(help="Closed-loop runs (default "
                                             "simulation.runs).")] = None,
    seed: Annotated[int | None, typer.Option(help="Random seed (default simulation.seed).")] = None,
    cycles: Annotated[int | None, typer.Option(help="Suffix cycles per run (default "
                                               "simulation.cycles).")] = None,
    initial: Annotated[str | None, typer.Option(help="Initial state, e.g. "
                                                "'x=6,y=2.5,theta=0'.")] = None,
    jobs: Annotated[int | None, typer.Option("--jobs", "-j", help="Processes for synthesis, "
                                             "if it must run.")] = None,
    as_json: JsonOpt = False, quiet: QuietOpt = False, debug: DebugOpt = False,
) -> None:
    """Closed loop of the true system under random disturbances, checked (sim.h5).

    Runs plan, route and synthesize first where their artifacts are missing or stale.
    """
    with _guard(debug):
        for name, v, lo in (("--runs", runs, 1), ("--seed", seed, 0), ("--cycles", cycles, 1)):
            if v is not None and v < lo:
                raise InputError(f"{name} must be >= {lo}")
        run = _run(problem, out_dir, force, quiet, as_json)
        init = _parse_state(initial, run.problem.state_names) if initial else None
        bar, update = _progress_display(quiet or as_json)
        synth = _synthesize_with(run, bar, update, jobs=jobs)
        if not (quiet or as_json):
            out.print(_synth_table(synth))
        _raise_if_failed(synth)
        res = run.simulate(force=force, runs=runs, seed=seed, cycles=cycles, initial=init)
        c = res.counts
        summary = {"success": res.success, "status": res.status, "message": res.message,
                   "runs": c.runs, "runs_ok": c.runs_ok, "steps": c.steps,
                   "counts": dict(c.__dict__), "file": str(run.path("sim"))}
        if as_json:
            _emit(summary)
        elif not quiet:
            t = Table(title="Closed loop", box=None)
            t.add_column("check")
            t.add_column("count", justify="right")
            for key, value in c.__dict__.items():
                t.add_row(key.replace("_", " "), str(value))
            out.print(t)
            mark = "[green]all checks hold[/]" if res.success else "[red]violations[/]"
            out.print(f"{mark}: {c.runs_ok}/{c.runs} runs ok   [dim]wrote {run.path('sim')}[/]")
        if not res.success:
            raise VerificationFailed(res.message)


def _synthesize_with(run: Any, bar: Any, update: Any, **kw: Any) -> Any:
    if bar is not None:
        with bar:
            return run.synthesize(progress=update, **kw)
    return run.synthesize(**kw)


@app.command()
def plot(
    problem: ProblemArg,
    out_dir: Annotated[Path | None, typer.Option("--out", help="Output folder of the run "
                                                 "(default runs/<name>/).")] = None,
    route_name: Annotated[str | None, typer.Option("--route", help="A route, e.g. 'p3->p2' "
                                                   "(default: the whole mission).")] = None,
    runs: Annotated[int, typer.Option("--runs", help="Trajectories to draw.")] = 1,
    output: Annotated[Path | None, typer.Option("--output", "-o", help="PNG or SVG file "
                                                "(default <out>/<route or mission>.png).")] = None,
    debug: DebugOpt = False,
) -> None:
    """Draw the paper's figure: map, refined partition, valid symbols, trajectories."""
    with _guard(debug):
        from hierlt import plotting

        if runs < 0:
            raise InputError("--runs must be >= 0")
        run = _run(problem, out_dir, False, True, False)
        planned = run.plan()
        routes = run.route()
        synth = run.synthesize()
        sim = run.simulation_on_disk() if runs > 0 else None
        chosen = list(range(min(runs, len(sim.runs)))) if sim is not None else []
        if route_name is not None:
            if route_name not in synth.routes:
                raise InputError(f"--route: no route {route_name!r}; the plan's routes are "
                                 f"{', '.join(synth.routes)}")
            fig = plotting.plot_route(run.problem, routes, synth, route_name, sim=sim,
                                      run=chosen)
        else:
            fig = plotting.plot_mission(run.problem, planned.plan, routes, synth, sim=sim,
                                        run=chosen)
        default = (route_name or "mission").replace("->", "-") + ".png"
        path = plotting.save(fig, output or run.out / default)
        out.print(str(path))


@app.command()
def show(file: Annotated[Path, typer.Argument(help="A hierlt HDF5 artifact.")],
         as_json: JsonOpt = False, debug: DebugOpt = False) -> None:
    """Summarize an HDF5 artifact: provenance, groups and datasets."""
    with _guard(debug):
        from hierlt.artifacts import summary

        s = summary(file)
        if as_json:
            _emit(s)
            return
        a = s["attrs"]
        head = (f"{a.get('encoding-type', '?')} v{a.get('encoding-version', '?')}  (hierlt "
                f"{a.get('hierlt-version', '?')}, schema {a.get('schema-version', '?')})")
        out.print(f"[bold]{_esc(str(file))}[/]  {_esc(head)}")
        for key in ("problem", "created", "inputs-sha256", "upstream-sha256", "content-sha256"):
            if key in a:
                out.print(f"  {key:16} {_esc(str(a[key]))}")
        for name, attrs in s["groups"].items():
            if name.count("/") > 2:
                continue
            extra = {k: v for k, v in attrs.items() if not k.startswith("encoding")
                     and not k.endswith(".json") and len(str(v)) < 80}
            out.print(f"  /{_esc(name)}  [dim]{_esc(str(attrs.get('encoding-type', '')))}[/] "
                      + _esc(" ".join(f"{k}={v}" for k, v in list(extra.items())[:8])))
        shown = 0
        for name, d in s["datasets"].items():
            if shown < 40:
                out.print(f"    {_esc(name)}  {tuple(d['shape'])} {d['dtype']}")
            shown += 1
        if shown > 40:
            out.print(f"    ... and {shown - 40} more datasets (use --json)")


def main() -> None:
    """Console entry point."""
    app()


if __name__ == "__main__":
    main()
