"""Benchmark of the LTL translators: the builtin one against Spot.

Run: ``.venv/bin/python bench/bench_ltl.py [--random 300] [--seed 2024]``

For each formula set (the Dwyer et al. specification patterns, the
Etessami-Holzmann and Somenzi-Bloem sets from ``spot.gen``, random formulas
from ``spot.randltl`` over 4 propositions, and the surveillance formulas of
the planning benchmark) it prints the total number of states and the median
and total translation time of each backend. Without Spot only the builtin
backend runs, on random formulas drawn here.
"""

from __future__ import annotations

import argparse
import random
import statistics
import time
from collections.abc import Callable

from hierlt.ltl import Buchi, translate_builtin, translate_spot
from hierlt.ltl import spot_available as has_spot

Translator = Callable[[str], Buchi]


def surveillance(n: int) -> str:
    return " & ".join(f"G F r{i}" for i in range(1, n + 1)) + f" & F r{n + 1} & (!r{n + 2} U r{n + 3})"


def random_formulas(n: int, seed: int) -> list[str]:
    """Random formulas (every operator, 4 propositions); Spot's randltl if installed."""
    if has_spot():
        import spot

        return [str(f) for f in spot.randltl(["a", "b", "c", "d"], n, seed=seed, tree_size=(5, 20))]
    rng = random.Random(seed)
    unary, binary = ["!", "X", "F", "G"], ["&", "|", "->", "<->", "xor", "U", "R", "W", "M"]

    def draw(size: int) -> str:
        if size <= 1:
            return rng.choice("abcd")
        if rng.random() < 0.35:
            return f"{rng.choice(unary)}({draw(size - 1)})"
        k = rng.randint(1, size - 2) if size > 2 else 1
        return f"({draw(k)}) {rng.choice(binary)} ({draw(size - 1 - k)})"

    return [draw(rng.randint(5, 20)) for _ in range(n)]


def formula_sets(n_random: int, seed: int) -> dict[str, list[str]]:
    sets: dict[str, list[str]] = {}
    if has_spot():
        import spot.gen as gen

        for name, pid in (("dac", gen.LTL_DAC_PATTERNS), ("eh", gen.LTL_EH_PATTERNS),
                          ("sb", gen.LTL_SB_PATTERNS)):
            sets[name] = [str(f) for f in gen.ltl_patterns(pid)]
    sets[f"random{n_random}"] = random_formulas(n_random, seed)
    sets["surveil"] = [surveillance(n) for n in (2, 4, 6, 8, 10)]
    return sets


def run(translate: Translator, formulas: list[str]) -> tuple[int, list[float]]:
    states, times = 0, []
    for f in formulas:
        t0 = time.perf_counter()
        aut = translate(f)
        times.append(time.perf_counter() - t0)
        states += aut.n_states
    return states, times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--random", type=int, default=300, help="number of random formulas")
    parser.add_argument("--seed", type=int, default=2024)
    args = parser.parse_args()
    backends: dict[str, Translator] = {"builtin": translate_builtin}
    if has_spot():
        backends["spot"] = translate_spot
    else:
        print("spot is not installed: builtin backend only")
    header = f"{'set':<10} {'n':>4}"
    for b in backends:
        header += f" | {b + ' states':>14} {'median ms':>9} {'total s':>8}"
    print(header)
    print("-" * len(header))
    totals = {b: [0, 0.0] for b in backends}
    for name, formulas in formula_sets(args.random, args.seed).items():
        row = f"{name:<10} {len(formulas):>4}"
        for b, translate in backends.items():
            states, times = run(translate, formulas)
            totals[b][0] += states
            totals[b][1] += sum(times)
            row += f" | {states:>14} {1e3 * statistics.median(times):>9.2f} {sum(times):>8.2f}"
        print(row)
    print("-" * len(header))
    row = f"{'all':<10} {'':>4}"
    for b in backends:
        row += f" | {totals[b][0]:>14} {'':>9} {totals[b][1]:>8.2f}"
    print(row)


if __name__ == "__main__":
    main()
