"""`station recipe check FILE`: validate a recipe, show its plan with each step's predicted time, or say in
one line what is wrong. The station's CLI calls check_command; this is the only module here that prints."""

from __future__ import annotations

import json
import sys
from dataclasses import asdict
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from station.engine.plan import Plan, resolve_settles

from .compiler import compile_recipe
from .errors import RecipeError
from .predict import Prediction, predict

EXIT_OK = 0
EXIT_INVALID = 2


def check_command(path: str | Path, json_out: bool = False, settle_for=None) -> int:
    """0 when the recipe compiles (warnings allowed), 2 when it does not. `settle_for` (a fixture model's
    settle_after) gives the model settles their seconds, as a run with that model would."""
    try:
        plan, warnings = compile_recipe(path)
    except RecipeError as e:
        if json_out:
            print(json.dumps({"ok": False, "error": e.as_dict(), "message": str(e)}, ensure_ascii=False))
        else:
            err = Console(stderr=True, highlight=False)
            err.print(f"[bold red]error:[/] {escape(str(e))}", soft_wrap=True)
        return EXIT_INVALID
    if settle_for is not None:
        plan = resolve_settles(plan, settle_for)
    pred = predict(plan)
    if json_out:
        print(json.dumps(_as_json(plan, pred, warnings), ensure_ascii=False))
        return EXIT_OK
    out = Console(highlight=False)
    out.print(_table(plan, pred))
    out.print(
        f"predicted {_mmss(pred.total)}: captures {pred.captures:.1f} s, motion {pred.motion:.1f} s, "
        f"settling {pred.settling:.1f} s, overhead {pred.overhead:.1f} s; "
        f"lower bound {_mmss(pred.lower_bound)} (captures + the least motion the poses need: "
        f"{pred.least_motion:.1f} s at the gimbal's maximum, best order, no settle)",
        soft_wrap=True,
    )
    err = Console(stderr=True, highlight=False)
    for w in warnings:
        err.print(f"[yellow]warning:[/] {escape(w)}", soft_wrap=True)
    out.print(
        f"[green]ok[/] {escape(str(path))}  sha256 {plan.recipe_sha256[:16]}…  {len(plan.limits)} limits"
    )
    return EXIT_OK


def _table(plan: Plan, pred: Prediction) -> Table:
    t = Table(title=f"{plan.recipe_name} {plan.recipe_version}  ({len(plan.steps)} plan steps)")
    t.add_column("#", justify="right")
    t.add_column("step")
    t.add_column("detail")
    t.add_column("s", justify="right")
    t.add_column("at", justify="right")
    elapsed = 0.0
    for n, (step, sec) in enumerate(zip(plan.steps, pred.step_seconds, strict=True)):
        elapsed += sec
        t.add_row(str(n), type(step).__name__, _detail(step), f"{sec:.2f}", _mmss(elapsed))
    return t


def _detail(step: object) -> str:
    d = asdict(step)  # type: ignore[call-overload]
    label = d.pop("label", "")
    rest = ", ".join(
        f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in d.items() if v is not None
    )
    return f"{escape(label)}  [dim]{escape(rest)}[/]" if rest else escape(label)


def _mmss(seconds: float) -> str:
    m, s = divmod(seconds, 60.0)
    return f"{int(m)}:{s:04.1f}"


def _as_json(plan: Plan, pred: Prediction, warnings: list[str]) -> dict:
    return {
        "ok": True,
        "recipe": {"name": plan.recipe_name, "version": plan.recipe_version, "sha256": plan.recipe_sha256},
        "steps": [
            {"kind": type(s).__name__, **asdict(s), "predicted_s": sec}
            for s, sec in zip(plan.steps, pred.step_seconds, strict=True)
        ],
        "limits": {k: asdict(v) for k, v in plan.limits.items()},
        "prediction": pred.as_dict(),
        "warnings": warnings,
    }


if __name__ == "__main__":  # a stand-in until the station CLI wires `station recipe check`
    sys.exit(check_command(sys.argv[1], json_out="--json" in sys.argv[2:]))
