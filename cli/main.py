"""The ``hierltl`` command line: parse options, call one library function, render.

Exit codes: 0 success; 1 the problem has no solution (unsatisfiable formula,
no route, no controller, a failed check) or a budget was reached; 2 bad input
(file, YAML, schema, formula, options); 3 an unexpected crash (a bug); 130
interrupted (SIGINT or SIGTERM). Errors are one line on stderr; ``--debug``
shows the traceback.
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from hierlt.errors import InputError, VerificationFailed

from .exits import OneLineErrors, exit_done, exit_now, guard, interrupts, quiet_unraisable
from .options import parse_box, parse_values, positive_finite, size_option
from .output import emit, err, esc, out, print_table, sym
from .views import progress_display, raise_if_failed, route_text, synth_json, synth_table

__all__ = ["app", "main"]



app = typer.Typer(cls=OneLineErrors, add_completion=True, no_args_is_help=True,
                  pretty_exceptions_enable=False,
                  help="Provably correct controllers for nonlinear systems under LTL "
                       "specifications (plan -> route -> synthesize -> simulate).")

ProblemArg = Annotated[Path, typer.Argument(help="The YAML problem file.", show_default=False)]
OutOpt = Annotated[Path | None, typer.Option("--out", "-o", help="Output folder of the run "
                                             "(default runs/<name>/).", show_default=False)]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout "
                                       "(non-finite numbers as \"inf\", \"-inf\", \"nan\").")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Rerun the stage even if its "
                                        "artifact is fresh.")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="Print only errors (and --json).")]
DebugOpt = Annotated[bool, typer.Option("--debug", envvar="HIERLTL_DEBUG", show_envvar=True,
                                        help="Show tracebacks.")]
JobsOpt = Annotated[int | None, typer.Option("--jobs", "-j", min=1, envvar="HIERLTL_JOBS",
                                             show_envvar=True, help="Parallel processes for "
                                             "synthesis (default: number of cores).")]

ProgressOpt = Annotated[bool, typer.Option("--progress", envvar="HIERLTL_PROGRESS", show_envvar=True,
                                           help="Show the progress bar even when stderr is "
                                           "not a terminal.")]


@dataclass
class _Settings:
    """The global options of this invocation (set by the app's callback)."""

    max_memory: int | None = None


_settings = _Settings()


def _version(value: bool) -> None:
    if value:
        from hierlt import __version__
        from hierlt.ltl import available_backends

        out.print(f"hierltl {__version__} (LTL backends: {', '.join(available_backends())})")
        raise typer.Exit()


@app.callback()
def _main(version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                                help="Print the version and exit.")] = False,
          max_memory: Annotated[str | None, typer.Option(
              "--max-memory", envvar="HIERLTL_MAX_MEMORY", show_envvar=True,
              callback=size_option, metavar="SIZE",
              help="Memory budget of a run, e.g. 8G or 512M (binary units).")] = None,
          ) -> None:
    """Provably correct controllers for nonlinear systems under LTL specifications."""
    global _settings
    _settings = _Settings(max_memory=max_memory)  # type: ignore[arg-type]  # the callback made it int


def _budget() -> dict[str, Any]:
    """The global budgets (``--max-memory``) as keyword arguments of a stage."""
    return {} if _settings.max_memory is None else {"max_memory": _settings.max_memory}



class _Notes:
    """The run's notes (reruns, loads, writes) on stderr, and which files were written."""

    def __init__(self, talk: bool) -> None:
        self.talk = talk
        self.written: set[str] = set()

    def __call__(self, message: str) -> None:
        if message.startswith("wrote "):
            self.written.add(message.removeprefix("wrote "))
        if self.talk:
            err.print(f"[dim]{esc(message)}[/]")

    def verb(self, path: Path) -> str:
        """``wrote`` if this command wrote ``path``, ``using`` if it only loaded it."""
        return "wrote" if str(path) in self.written else "using"


def _run(problem_file: Path, out_dir: Path | None, force: bool, talk: bool) -> tuple[Any, _Notes]:
    from hierlt.pipeline import Run
    from hierlt.problem import load_problem

    problem = load_problem(problem_file)
    notes = _Notes(talk)
    return Run(problem, out_dir, force=force, notify=notes), notes


@app.command()
def check(problem: ProblemArg, as_json: JsonOpt = False, debug: DebugOpt = False) -> None:
    """Validate a problem file and summarize it."""
    with guard(debug):
        from hierlt.dynamics.domain import check_domain
        from hierlt.problem import load_problem
        from hierlt.synth import check_lookahead

        p = load_problem(problem)
        dyn = p.vector_field
        check_domain(dyn, p.state_lower, p.state_upper, p.input_values, p.d_lower, p.d_upper)
        check_lookahead(p)
        sparsity = dyn.sparsity()
        ws = p.workspace
        summary: dict[str, Any] = {
            "name": p.name, "state": {s.name: [s.lo, s.hi] for s in p.state},
            "periodic": [s.name for s in p.state if s.periodic],
            "grid": list(ws.cells), "dims": list(ws.dims), "obstacles": len(ws.obstacles),
            "free_cells": int(ws.free_mask().sum()),
            "regions": {n: list(c) for n, c in ws.regions},
            "region_cells": {n: sorted(map(list, a)) for n, a in ws.region_areas.items()},
            "inputs": len(p.input_values), "input_names": list(p.input_names),
            "disturbance": {n: [lo, hi] for n, lo, hi in p.disturbance},
            "tau": p.tau, "formula": p.spec.formula, "start": p.spec.start,
            "jacobian_sparsity": {
                "columns": list(p.state_names) + list(p.disturbance_names),
                "rows": {s: "".join("x" if b else "." for b in row)
                         for s, row in zip(p.state_names, sparsity, strict=True)}},
        }
        if as_json:
            emit(summary)
            return
        out.print(f"[bold]{esc(p.name)}[/]: {esc(str(problem))} is valid")
        state = ", ".join(f"{s.name} in [{s.lo:g}, {s.hi:g}]" + (" (periodic)" if s.periodic else "")
                          for s in p.state)
        out.print(f"  state     {state}")
        out.print(f"  grid      {' x '.join(map(str, ws.cells))} over {', '.join(ws.dims)}: "
                  f"{len(ws.obstacles)} obstacles, {summary['free_cells']} free cells")
        areas = ws.region_areas
        out.print("  regions   " + ", ".join(
            f"{n} {list(c)}" + (f" ({len(areas[n])} cells)" if len(areas[n]) > 1 else "")
            for n, c in ws.regions))
        out.print(f"  inputs    {len(p.input_values)} = " +
                  " x ".join(f"{n}({len(v)})" for n, v in p.inputs))
        out.print(f"  formula   {esc(p.spec.formula)}   (start {p.spec.start})")
        table = Table(title="Jacobian sparsity of f (x = structurally nonzero)", box=None)
        table.add_column("")
        for c in summary["jacobian_sparsity"]["columns"]:
            table.add_column(c, justify="center")
        for s, row in zip(p.state_names, sparsity, strict=True):
            table.add_row(f"d{s}/", *("x" if b else "." for b in row))
        print_table(table)


@app.command()
def ltl2ba(
    formulas: Annotated[list[str], typer.Argument(help="LTL formulas (Spot syntax).")],
    fmt: Annotated[str, typer.Option("--format", help="hoa or dot.")] = "hoa",
    backend: Annotated[str, typer.Option(help="auto, spot or builtin.")] = "auto",
    debug: DebugOpt = False,
) -> None:
    """Translate LTL formulas to state-based Büchi automata (HOA v1 or dot)."""
    with guard(debug):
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
    with guard(debug):
        if backend is not None:
            from hierlt.ltl import check_backend
            check_backend(backend, "--backend")
        run, notes = _run(problem, out_dir, force, not (quiet or as_json))
        res = run.plan(backend=backend, force=force or backend is not None)
        p = res.plan
        data = {"prefix": list(p.prefix), "suffix": list(p.suffix), "cost": p.cost,
                "pairs": [list(x) for x in p.pairs], "backend": res.backend,
                "automaton_states": res.automaton_states,
                "product_states": p.product_states, "file": str(run.path("plan"))}
        if as_json:
            emit(data)
        elif not quiet:
            out.print(f"plan  {' '.join(p.prefix)} ({' '.join(p.suffix)})^{sym('ω')}   cost "
                      f"{p.cost:g} (prefix {p.prefix_cost:g} + {sym('β')}{sym('·')}suffix "
                      f"{p.suffix_cost:g})")
            out.print(f"pairs {', '.join(f'{a}->{b}' for a, b in p.pairs)}")
            out.print(f"[dim]{res.backend} automaton: {res.automaton_states} states; product: "
                      f"{p.product_states} states; {res.seconds * 1e3:.1f} ms[/]")


@app.command()
def route(problem: ProblemArg, out_dir: OutOpt = None, force: ForceOpt = False,
          as_json: JsonOpt = False, quiet: QuietOpt = False, debug: DebugOpt = False) -> None:
    """Layer 2: a shortest obstacle-free cell route per pair of the plan (route.h5)."""
    with guard(debug):
        run, notes = _run(problem, out_dir, force, not (quiet or as_json))
        rs = run.route(force=force)
        if as_json:
            emit({"routes": {k: v.tolist() for k, v in rs.routes.items()},
                   "file": str(run.path("route"))})
        elif not quiet:
            for name, cells in rs.routes.items():
                out.print(f"{name:>10}  {len(cells) - 1:3d} steps  {route_text(cells)}")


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
    with guard(debug):
        import dataclasses

        from hierlt.problem import load_problem
        from hierlt.synth import make_reach

        p = load_problem(problem)
        lo, hi = parse_box(box, p.state_names)
        u = parse_values(input_, p.input_names, "--input")
        syn = dataclasses.replace(p.synthesis, global_bounds=global_bounds,
                                  substeps=substeps if substeps is not None else
                                  p.synthesis.substeps)
        if substeps is not None and substeps < 1:
            raise InputError("--substeps must be >= 1")
        rs = make_reach(dataclasses.replace(p, synthesis=syn))
        rlo, rhi = rs.reach(lo[None], hi[None], u[None])
        if as_json:
            emit({"lower": rlo[0].tolist(), "upper": rhi[0].tolist()})
            return
        for name, a, b in zip(p.state_names, rlo[0], rhi[0], strict=True):
            out.print(f"{name:>8} in [{a:.9g}, {b:.9g}]   width {b - a:.6g}")


@app.command()
def synthesize(
    problem: ProblemArg, out_dir: OutOpt = None, force: ForceOpt = False,
    jobs: JobsOpt = None,
    time_limit: Annotated[float | None, typer.Option(
        callback=positive_finite, envvar="HIERLTL_TIME_LIMIT", show_envvar=True,
        help="Seconds for the whole synthesis.")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue from the checkpoints "
                                         "of an interrupted run.")] = False,
    checkpoint_every: Annotated[float, typer.Option(callback=positive_finite,
                                                    help="Seconds between checkpoints of a "
                                                    "running route.")] = 30.0,
    scheduler: Annotated[str | None, typer.Option(
        "--scheduler", envvar="HIERLTL_SCHEDULER", show_envvar=True, metavar="ADDRESS",
        help="Run the routes on a dask.distributed scheduler, e.g. tcp://host:8786 "
             "(needs the 'dask' extra: pip install 'hierltl\\[dask]').")] = None,
    as_json: JsonOpt = False, quiet: QuietOpt = False, progress: ProgressOpt = False,
    debug: DebugOpt = False,
) -> None:
    """Layer 3: abstraction refinement per route, then the certificate (synth.h5).

    Every route is checkpointed as soon as it is done; --resume picks up an
    interrupted run (even one killed with kill -9) where it stopped.
    """
    t0 = time.perf_counter()
    with guard(debug), _executor(scheduler) as executor:
        run, notes = _run(problem, out_dir, force, not (quiet or as_json))
        res = _synthesize_with(run, quiet or as_json, progress, force=force or resume, jobs=jobs,
                               time_limit=time_limit, resume=resume,
                               checkpoint_every=checkpoint_every,
                               **({"executor": executor} if executor is not None else {}))
        if as_json:
            emit(synth_json(res, run.path("synth")))
        elif not quiet:
            print_table(synth_table(res))
            out.print(f"[dim]{time.perf_counter() - t0:.1f} s in all; "
                      f"{notes.verb(run.path('synth'))} {run.path('synth')}[/]")
        raise_if_failed(res)


@contextlib.contextmanager
def _executor(scheduler: str | None) -> Iterator[Any]:
    """A ``dask.distributed`` executor on the scheduler at ``scheduler`` (None: none)."""
    if scheduler is None:
        yield None
        return
    try:
        from distributed import Client
    except ImportError:
        raise InputError("--scheduler needs dask.distributed: pip install "
                         "'hierltl[dask]'") from None
    try:
        client = Client(scheduler, timeout=10)
    except (OSError, TimeoutError, ValueError) as e:
        raise InputError(f"--scheduler {scheduler}: cannot connect ({e})") from None
    try:
        yield client.get_executor()
    finally:
        client.close()


@app.command()
def verify(problem: ProblemArg, out_dir: OutOpt = None, as_json: JsonOpt = False,
           quiet: QuietOpt = False, debug: DebugOpt = False) -> None:
    """Re-check every controller in synth.h5 with fresh reach computations."""
    with guard(debug):
        run, notes = _run(problem, out_dir, False, not (quiet or as_json))
        certs = run.verify()
        if as_json:
            emit({name: {"ok": c.ok, "checked": c.checked, "message": c.message}
                   for name, c in certs.items()})
        elif not quiet:
            for name, c in certs.items():
                mark = "[green]ok[/]" if c.ok else "[red]FAILED[/]"
                out.print(f"{name:>10}  {mark}  {esc(c.message)}")
        bad = [n for n, c in certs.items() if not c.ok]
        if bad:
            raise VerificationFailed(f"{run.path('synth')}:/routes/{bad[0]}: "
                                     f"{certs[bad[0]].message}")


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
    measurement_noise: Annotated[str | None, typer.Option(
        help="Bound of the measurement noise per state, e.g. 'x=0.02,y=0.02,theta=0.01' "
             "(default simulation.measurement_noise).")] = None,
    adversarial: Annotated[bool, typer.Option(
        "--adversarial", help="Choose the measured state and the disturbance against the "
                              "controller (default simulation.adversarial).")] = False,
    jobs: JobsOpt = None,
    as_json: JsonOpt = False, quiet: QuietOpt = False, progress: ProgressOpt = False,
    debug: DebugOpt = False,
) -> None:
    """Closed loop of the true system under random (or chosen) disturbances, checked (sim.h5).

    Runs plan, route and synthesize first where their artifacts are missing or stale.
    """
    with guard(debug):
        for name, v, lo in (("--runs", runs, 1), ("--seed", seed, 0), ("--cycles", cycles, 1)):
            if v is not None and v < lo:
                raise InputError(f"{name} must be >= {lo}")
        run, notes = _run(problem, out_dir, force, not (quiet or as_json))
        init = parse_values(initial, run.problem.state_names, "--initial") if initial else None
        synth = _synthesize_with(run, quiet or as_json, progress, jobs=jobs, force=False)
        if not (quiet or as_json):
            print_table(synth_table(synth))
        raise_if_failed(synth)
        noise = parse_values(measurement_noise, run.problem.state_names,
                             "--measurement-noise") if measurement_noise else None
        if noise is not None:
            noise = dict(zip(run.problem.state_names, noise)) if not isinstance(noise, dict) \
                else noise
        res = run.simulate(force=force, runs=runs, seed=seed, cycles=cycles, initial=init,
                           measurement_noise=noise, adversarial=True if adversarial else None,
                           **_budget())
        c = res.counts
        summary = {"success": res.success, "status": res.status, "message": res.message,
                   "runs": c.runs, "runs_ok": c.runs_ok, "steps": c.steps,
                   "counts": dict(c.__dict__), "file": str(run.path("sim"))}
        if as_json:
            emit(summary)
        elif not quiet:
            t = Table(title="Closed loop", box=None)
            t.add_column("check")
            t.add_column("count", justify="right")
            for key, value in c.__dict__.items():
                t.add_row(key.replace("_", " "), str(value))
            print_table(t)
            mark = "[green]all checks hold[/]" if res.success else "[red]violations[/]"
            out.print(f"{mark}: {c.runs_ok}/{c.runs} runs ok   [dim]{notes.verb(run.path('sim'))} "
                      f"{run.path('sim')}[/]")
        if not res.success:
            raise VerificationFailed(res.message)


def _synthesize_with(run: Any, quiet: bool, progress: bool, **kw: Any) -> Any:
    """``run.synthesize(**kw)`` under the progress bar, with the global budgets."""
    _compile_reach(run, quiet)
    bar, update = progress_display(quiet, progress)
    kw.update(_budget())
    if bar is None:
        return run.synthesize(**kw)
    with bar:
        return run.synthesize(progress=update, **kw)


def _compile_reach(run: Any, quiet: bool) -> None:
    """Compile the reach kernel once per machine, before the routes start: said on the
    terminal, and done here rather than in each pool worker."""
    from hierlt.reach import kernel

    if run.problem.synthesis.validated or kernel.is_cached():
        return  # (loading it is part of the first reach call)
    if not quiet:
        out.print("[dim]compiling the reach kernel: once per machine, about a minute ...[/]")
    seconds = kernel.warm()
    if not quiet:
        out.print(f"[dim]compiled in {seconds:.0f} s[/]")


@app.command()
def plot(
    problem: ProblemArg,
    out_dir: OutOpt = None,
    route_name: Annotated[str | None, typer.Option("--route", help="A route, e.g. 'p3->p2' "
                                                   "(default: the whole mission).")] = None,
    runs: Annotated[int, typer.Option("--runs", help="Trajectories to draw.")] = 1,
    image: Annotated[Path | None, typer.Option("--image", help="The PNG or SVG file to write "
                                               "(default <out>/<route or mission>.png).")] = None,
    quiet: QuietOpt = False, debug: DebugOpt = False,
) -> None:
    """Draw the paper's figure: map, refined partition, valid symbols, trajectories.

    Runs plan, route and synthesize first where their artifacts are missing or stale,
    and says so.
    """
    with guard(debug):
        from hierlt import plotting

        if runs < 0:
            raise InputError("--runs must be >= 0")
        run, _ = _run(problem, out_dir, False, not quiet)
        planned = run.plan()
        routes = run.route()
        synth = _synthesize_with(run, quiet, False)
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
        path = plotting.save(fig, image or run.out / default)
        if not quiet:
            out.print(f"wrote {esc(path)}")


@app.command()
def show(file: Annotated[Path, typer.Argument(help="A hierlt HDF5 artifact.")],
         as_json: JsonOpt = False, debug: DebugOpt = False) -> None:
    """Summarize an HDF5 artifact: provenance, groups and datasets."""
    with guard(debug):
        from hierlt.artifacts import summary

        s = summary(file)
        if as_json:
            emit(s)
            return
        a = s["attrs"]
        head = (f"{a.get('encoding-type', '?')} v{a.get('encoding-version', '?')}  (hierlt "
                f"{a.get('hierlt-version', '?')}, schema {a.get('schema-version', '?')})")
        out.print(f"[bold]{esc(str(file))}[/]  {esc(head)}")
        for key in ("problem", "created", "inputs-sha256", "upstream-sha256", "content-sha256"):
            if key in a:
                out.print(f"  {key:16} {esc(str(a[key]))}")
        for name, attrs in s["groups"].items():
            if name.count("/") > 2:
                continue
            extra = {k: v for k, v in attrs.items() if not k.startswith("encoding")
                     and not k.endswith(".json") and len(str(v)) < 80}
            out.print(f"  /{esc(name)}  [dim]{esc(str(attrs.get('encoding-type', '')))}[/] "
                      + esc(" ".join(f"{k}={v}" for k, v in list(extra.items())[:8])))
        shown = 0
        for name, d in s["datasets"].items():
            if shown < 40:
                out.print(f"    {esc(name)}  {tuple(d['shape'])} {d['dtype']}")
            shown += 1
        if shown > 40:
            out.print(f"    ... and {shown - 40} more datasets (use --json)")


def main() -> None:
    """Console entry point: SIGTERM interrupts like Ctrl-C; unencodable characters never crash.

    An interrupted run ends within a second of the signal: once its checkpoints are
    written and its workers killed, the process exits at once (:func:`.exits.exit_now`).
    A finished one runs the ``atexit`` functions and skips the interpreter's teardown
    (:func:`.exits.exit_done`).
    """
    from hierlt.limits import interrupt_requested

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, interrupts)
    sys.unraisablehook = quiet_unraisable
    # After a quick exit the resource tracker unlinks what a killed pool left: quietly.
    os.environ["PYTHONWARNINGS"] = ",".join(filter(None, [
        os.environ.get("PYTHONWARNINGS"), "ignore:::multiprocessing.resource_tracker"]))
    for stream in (sys.stdout, sys.stderr):
        if isinstance(stream, io.TextIOWrapper):
            stream.reconfigure(errors="replace")
    try:
        app()
    except KeyboardInterrupt:               # outside a command's guard (e.g. while starting)
        err.print("interrupted")
        exit_now(130)
    except SystemExit as e:
        if interrupt_requested():
            exit_now(e.code if isinstance(e.code, int) else 130)
        exit_done(e.code)


if __name__ == "__main__":
    main()
