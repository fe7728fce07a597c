"""The ``brdf-fit`` command line.  Each command is a thin layer over one library entry point."""
from __future__ import annotations

import functools
import inspect
import json
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from pathlib import Path
from typing import Any, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Column, Table

from .errors import FitterError


def dumps_strict(obj) -> str:
    from .fit.result import dumps_strict as strict

    return strict(obj)

app = typer.Typer(
    name="brdf-fit",
    help="Fit analytic reflectance models (Lambert, Phong, Blinn-Phong, Fresnel, microfacet) to "
         "measured BRDF data, with error bars, and export presets for renderers.\n\n"
         "Start with `brdf-fit info FILE` to see what a measurement holds, then `brdf-fit fit FILE`.",
    no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False, rich_markup_mode=None,
)
out = Console()
err = Console(stderr=True)


def parse_options(pairs: list[str] | None) -> dict:
    """``["key=value", ...]`` -> dict; values stay strings (each reader converts)."""
    result = {}
    for p in pairs or []:
        key, eq, value = p.partition("=")
        if not eq or not key:
            raise FitterError(f"--option takes KEY=VALUE, got '{p}'")
        result[key.strip()] = value.strip()
    return result


def colour_settings(space, illuminant, observer, adaptation):
    from .colour import ColourSettings

    return ColourSettings(space, illuminant, observer, adaptation)


def _field(path: str):
    """The ``FitSettings`` field a dotted path names (``loss``, ``mcmc.walkers``)."""
    from .settings import FitSettings

    model: Any = FitSettings
    *heads, last = path.split(".")
    for head in heads:
        model = model.model_fields[head].annotation  # a nested settings model (Mcmc, Spectral)
    return model.model_fields[last]


def _split_formats(text: str) -> list[str]:
    formats = [x.strip() for x in text.split(",") if x.strip()]
    if not formats:
        raise FitterError("--export takes a comma-separated list of preset formats (see `brdf-fit formats`)")
    return formats


@dataclass(frozen=True)
class Flag:
    """A command-line option that sets one ``FitSettings`` field.  Its help text and default are the
    field's own, so an option and its batch YAML key cannot drift apart."""

    path: str                                   # the field: "loss", "mcmc.walkers", "spectral.space"
    decls: tuple[str, ...]                      # the option's names
    kind: Any = str                             # what typer parses the option's text as
    parse: Optional[Callable[[Any], Any]] = None  # the parsed option -> the field's value
    unset: bool = False                         # default None: the help names the field's default
    more: str = ""                              # help after the field's description
    keywords: dict = dataclass_field(default_factory=dict)  # more typer.Option keywords (min, metavar)

    @property
    def param(self) -> str:
        return self.path.replace(".", "_")

    def default(self):
        if self.unset or self.parse is not None:
            return None
        return _field(self.path).get_default(call_default_factory=True)

    def annotation(self):
        return self.kind if self.default() is not None else Optional[self.kind]

    def option(self):
        text = _field(self.path).description or ""
        text = (text + "." if text else "") + self.more  # as written: a value such as l2 or lm keeps its case
        if self.unset:
            text += f" Default: {_field(self.path).get_default(call_default_factory=True)}."
        return typer.Option(self.default(), *self.decls, help=text, **self.keywords)


MCMC_FLAGS = (Flag("mcmc.walkers", ("--walkers",), int, keywords={"min": 4}),
              Flag("mcmc.steps", ("--steps",), int, keywords={"min": 10}),
              Flag("mcmc.seed", ("--seed",), int))
SPACE, ILLUMINANT, OBSERVER, ADAPTATION = (Flag(f"spectral.{name}", (f"--{name}",))
                                           for name in ("space", "illuminant", "observer", "adaptation"))
FORMAT = Flag("format", ("--format", "-f"))
OPTION = Flag("options", ("--option", "-O"), list[str], parse_options,
              more=" For example parameterisation=stark_2d, for an EXR without fitter's header "
                   "attributes; repeat for several.", keywords={"metavar": "KEY=VALUE"})
FIT_FLAGS = (
    Flag("model", ("--model", "-m"), unset=True, more=" See `brdf-fit models`."),
    Flag("loss", ("--loss", "-l")),
    Flag("noise", ("--noise",)),
    Flag("solver", ("--solver", "-s")),
    Flag("fix", ("--fix",), list[str], lambda v: parse_values(v, "--fix"), keywords={"metavar": "NAME=VALUE"}),
    Flag("init", ("--init",), list[str], lambda v: parse_values(v, "--init"), keywords={"metavar": "NAME=VALUE"}),
    Flag("untie", ("--untie",), list[str], list, keywords={"metavar": "NAME"}),
    Flag("robust", ("--robust",)),
    Flag("f_scale", ("--f-scale",), float),
    Flag("starts", ("--starts",), int, keywords={"min": 1}),
    Flag("uncertainty", ("--uncertainty", "-u")),
    *MCMC_FLAGS,
    Flag("exports", ("--export", "-e"), str, _split_formats, more=" Comma-separated.",
         keywords={"metavar": "FORMATS"}),
    Flag("spectral.method", ("--spectral",)),
    SPACE, ILLUMINANT, OBSERVER, ADAPTATION,
    Flag("report", ("--report", "-r"), bool),
    FORMAT, OPTION,
)
SpaceOpt, IlluminantOpt, ObserverOpt, AdaptOpt = (f.option() for f in (SPACE, ILLUMINANT, OBSERVER, ADAPTATION))
FormatOpt, OptionOpt = FORMAT.option(), OPTION.option()


def takes_settings(*flags: Flag):
    """Give a command one option per flag in place of its ``settings`` parameter, which then
    receives the ``FitSettings`` those options make (a bad value: one line naming its option)."""
    from .settings import validated

    def wrap(command):
        signature = inspect.signature(command)
        own = list(signature.parameters.values())
        at = [p.name for p in own].index("settings")
        options = [inspect.Parameter(f.param, inspect.Parameter.KEYWORD_ONLY, default=f.option(),
                                     annotation=f.annotation()) for f in flags]
        kinds = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own[at + 1:]]
        names = {f.path: f.decls[0] for f in flags}

        @functools.wraps(command)
        def run(**given):
            values: dict = {}
            for f in flags:
                value = given.pop(f.param)
                if value is None:
                    continue
                head, _, tail = f.path.rpartition(".")
                (values.setdefault(head, {}) if head else values)[tail] = f.parse(value) if f.parse else value
            return command(settings=validated(values, names=names), **given)

        run.__signature__ = signature.replace(parameters=[*own[:at], *options, *kinds])  # pyright: ignore
        run.__annotations__ = {**command.__annotations__, **{f.param: f.annotation() for f in flags}}
        run.__annotations__.pop("settings", None)
        return run
    return wrap


@app.command()
def info(path: Path = typer.Argument(..., help="A measurement or optical-constants file."),
         format: Optional[str] = FormatOpt, option: Optional[list[str]] = OptionOpt,
         json_out: bool = typer.Option(False, "--json", help="Print JSON for machines.")):
    """Show what a measurement file holds: format, samples, masked bins, channels, angular
    coverage (degrees), value ranges and warnings."""
    from .io import load_any
    from .io.optical import OpticalConstants

    obj = load_any(path, format, parse_options(option))
    summary = obj.summary()
    if json_out:
        out.print_json(dumps_strict(summary))
        return
    if isinstance(obj, OpticalConstants):
        out.print(f"[bold]{path}[/]: optical constants ({', '.join(summary['blocks'])}), "
                  f"{summary['range_um'][0]:g}-{summary['range_um'][1]:g} um")
        t = Table("wavelength", "n", "k")
        for lam, (n, k) in summary["samples"].items():
            t.add_row(lam, f"{n:.4f}", f"{k:.4f}")
        out.print(t)
        return
    out.print(f"[bold]{path}[/]  format [cyan]{summary['format']}[/]")
    out.print(f"samples {summary['samples']:,}  valid {summary['valid']:,}  masked "
              f"{summary['masked']:,}  channels {summary['n_channels']} "
              f"({', '.join(map(str, summary['channels']))})")
    out.print(f"stored as {'BRDF' if summary['stored_cosine'] == 'none' else 'BRDF x ' + summary['stored_cosine']}"
              f" (converted to BRDF, 1/sr)  colour space {summary['colour_space']}")
    if summary["grid"]:
        g = summary["grid"]
        out.print(f"grid {g['parameterisation']} {' x '.join(map(str, g['shape']))}")
    t = Table("angle", "min (deg)", "max (deg)")
    for k, (lo, hi) in summary["coverage_deg"].items():
        t.add_row(k, f"{lo:.2f}", f"{hi:.2f}")
    out.print(t)
    vr = summary["value_range"]
    names = list(vr)
    if len(names) > 6:
        names = names[:3] + names[-3:]
    t = Table("channel", "min (1/sr)", "max (1/sr)")
    for c in names:
        if vr[c] is not None:
            t.add_row(c, f"{vr[c][0]:.4g}", f"{vr[c][1]:.4g}")
    out.print(t)
    from rich.markup import escape

    for w in summary["notes"]:
        out.print(f"note: {escape(w)}")
    for w in summary["warnings"]:
        out.print(f"[yellow]warning:[/] {escape(w)}")


def parse_values(pairs: list[str] | None, what: str) -> dict:
    """``["kd=0.5", "eta=0.2,0.4,1.4"]`` -> {"kd": 0.5, "eta": [0.2, 0.4, 1.4]}."""
    out = {}
    for p in pairs or []:
        key, eq, value = p.partition("=")
        if not eq or not key:
            raise FitterError(f"{what} takes NAME=VALUE or NAME=R,G,B, got '{p}'")
        try:
            nums = [float(x) for x in value.split(",")]
        except ValueError:
            raise FitterError(f"{what} {key}: '{value}' is not a number or a comma-separated list") from None
        if not all(math.isfinite(x) for x in nums):
            raise FitterError(f"{what} {key}: '{value}' is not a finite number")
        key = key.strip()
        given = nums[0] if len(nums) == 1 else nums
        if key in out and out[key] != given:
            raise FitterError(f"{what} {key} is given twice, with different values ({out[key]} and {given})")
        out[key] = given
    return out


@app.command()
@takes_settings(*FIT_FLAGS)
def fit(path: Path = typer.Argument(..., help="Measurement file (MERL .binary, ALTA .dat, CSV table, EXR slice, ...)."),
        models: Optional[str] = typer.Option(None, "--models", metavar="A,B,...|auto",
                                             help="Fit several models and rank them by BIC, each with its "
                                                  "verdict ('auto': lambert, lambert+ggx*fresnel, "
                                                  "lambert+beckmann*fresnel, lambert+blinn-phong-normalized*schlick, "
                                                  "lambert+ggx*fresnel+ggx*fresnel). Presets and the report "
                                                  "are written for the best."),
        settings: Any = None,
        out_dir: Path = typer.Option(Path("fits"), "--out", "-o", help="Folder for NAME.fit.json."),
        name: Optional[str] = typer.Option(None, "--name", "-n", help="Output name (default: the input's name)."),
        json_out: bool = typer.Option(False, "--json", help="Print the result JSON instead of the report.")):
    """Fit a model to a measurement: prints an lmfit-style report (values, standard errors, correlations, goodness of fit, the noise model and a verdict on the fit) and writes OUT/NAME.fit.json atomically.

    Spectral measurements (a spectrophotometer export, a table with wavelength channels) are fitted in RGB: --spectral, --space, --illuminant, --observer and --adaptation say how, and the result records it. A scan with one reading gives the Lambert albedo: --model lambert.

    Example: brdf-fit fit data/gold-ggx.binary.gz --model lambert+ggx*fresnel --loss ngan
    """  # noqa: E501  (one line per paragraph: the help wraps them to the terminal)
    from .runtime.atomic import file_sha256
    from .runtime.naming import safe_name, stem_of, writable_folder
    from .runtime.timing import TerminalProgress, recording
    from .workflow import finish, fit_measurement, load_input

    if models and "model" in settings.model_fields_set:
        raise FitterError("give --model or --models, not both")
    specs = _model_list(models) if models else [settings.model]
    writable_folder(out_dir)
    command = "brdf-fit " + " ".join(sys.argv[1:])
    with recording(TerminalProgress(err) if err.is_terminal else None) as timings:
        measurement = load_input(path, settings)
        sha = file_sha256(path)  # the file's own hash (what sha256sum prints), beside the data's
        fitted = [fit_measurement(measurement, settings, command, spec, source_sha256=sha) for spec in specs]
        label = name or stem_of(path)
        stem = safe_name(label)
        if len(fitted) > 1:
            best = _rank_models([r for r, _ in fitted], out_dir, stem)
            result, data = next((r, d) for r, d in fitted if r is best)
        else:
            result, data = fitted[0]
        outcome = finish(result, data, settings, out_dir, label, progress=err.is_terminal)
    err.print(timings.summary(), highlight=False, markup=False, soft_wrap=True)
    if json_out:
        out.print_json(outcome.result.dumps())
    else:
        out.print(outcome.result.report(), highlight=False, markup=False, soft_wrap=True)
        _print_verdict(outcome.result)
    for p in outcome.files:
        err.print(f"wrote {p}")
    _print_fidelity(outcome.result, settings.exports, label)


def _print_fidelity(result, formats, name) -> None:
    """How faithful each preset written is (exact, or its approximation's error), on stderr: the
    lines the export recorded in the result, else computed here."""
    if not formats:
        return
    from .presets import parse_formats

    wanted = parse_formats(formats)
    lines = [x for x in (result.extra or {}).get("preset_fidelity") or [] if x.split(":", 1)[0] in wanted]
    if [x.split(":", 1)[0] for x in lines] != wanted:  # a saved fit exported again, other formats
        from .presets import fidelity

        lines = fidelity(result, wanted, name)
    for line in lines:
        colour = "green" if ": exact" in line or line.endswith("exact (the fitted model tabulated)") else "yellow"
        err.print(f"[{colour}]preset[/] {escape(line)}", highlight=False, soft_wrap=True)
    for line in (result.extra or {}).get("preset_renders") or []:
        err.print(escape(line), highlight=False, soft_wrap=True)


AUTO_MODELS = ("lambert", "lambert+ggx*fresnel", "lambert+beckmann*fresnel",
               "lambert+blinn-phong-normalized*schlick", "lambert+ggx*fresnel+ggx*fresnel")


def _model_list(models: str) -> list[str]:
    from .models.model import parse_model

    specs = list(AUTO_MODELS) if models.strip() == "auto" else [m.strip() for m in models.split(",") if m.strip()]
    if not specs:
        raise FitterError("--models takes a comma-separated list of model specs, or 'auto'")
    for spec in specs:
        parse_model(spec, 3)  # an unknown name fails before any work
    return list(dict.fromkeys(specs))


TYPICAL = "typ. error"  # the column of the fit's typical error (fitter.fit.adequacy.TYPICAL_MEANING)


def _percent(typical) -> str:
    """A typical error (:attr:`~fitter.fit.result.FitResult.typical_error`, or a manifest's copy)
    as a table cell: its median in percent, or nothing."""
    from .fit.result import typical_median

    median = typical_median(typical)
    return "" if median is None else f"{100 * median:.3g}%"


def _rank_models(results, out_dir, stem):
    """Write every model's fit, print the ranking by BIC with each verdict; the best is returned."""
    from .batch.tasks import model_tag
    from .fit.result import ranked
    from .runtime import atomic
    from .runtime.naming import confined

    order = ranked(results, lambda r: r.bic)
    t = Table("rank", title=f"{stem}: models ranked by BIC")
    t.add_column("model", overflow="fold")  # full names: Beckmann and Blinn-Phong must not read the same
    for col in ("BIC", "delta BIC", "redchi"):
        t.add_column(col)
    for col in ("verdict", TYPICAL):  # whole words: the model's name folds instead
        t.add_column(col, no_wrap=True, min_width=len("questionable") if col == "verdict" else None)
    best = order[0].bic
    for i, r in enumerate(order, 1):
        grade = (r.verdict or {}).get("grade", "?")
        colour = {"good": "green", "questionable": "yellow", "inadequate": "red"}.get(grade, "white")
        t.add_row(str(i), escape(r.model), f"{r.bic:.6g}", f"{r.bic - best:.4g}", f"{r.redchi:.4g}",
                  f"[{colour}]{grade}[/]", _percent(r.typical_error))
        target = confined(out_dir, f"{stem}-{model_tag(r.model)}.fit.json")
        atomic.write_text(target, r.dumps())
        err.print(f"wrote {target}")
    out.print(t)
    err.print(f"best by BIC: {order[0].model} (its fit follows and is written as {stem}.fit.json)")
    return order[0]


def _print_verdict(result):
    v = result.verdict or {}
    grade = v.get("grade")
    if grade == "good":
        err.print("[green]verdict: good[/] (the fit matches the data to within the estimated noise)")
    elif grade is not None:
        colour = "red" if grade == "inadequate" else "yellow"
        err.print(f"[{colour}]verdict: {escape(grade.upper())}[/]: {escape('; '.join(v.get('reasons', [])))}",
                  highlight=False, soft_wrap=True)
        if v.get("suggestions"):
            err.print(f"  try: {escape('; '.join(v['suggestions']))}", highlight=False, soft_wrap=True)
    for note in v.get("notes") or []:
        err.print(f"  note: {escape(note)}", highlight=False, soft_wrap=True)


@app.command()
@takes_settings(*MCMC_FLAGS)
def posterior(fit_json: Path = typer.Argument(..., help="A NAME.fit.json written by `brdf-fit fit`."),
              data: Optional[Path] = typer.Option(None, "--data", "-d", help="The measurement the fit was made on "
                                                  "(default: the path recorded in the fit)."),
              settings: Any = None,
              format: Optional[str] = FormatOpt,
              option: Optional[list[str]] = OptionOpt):
    """Sample the posterior of a saved fit with emcee (resumes a saved chain), add the summaries
    to the fit's JSON and write a corner plot beside it."""
    from .fit import FitResult
    from .io import load
    from .runtime import atomic
    from .runtime.naming import stem_of
    from .uncertainty import check_data
    from .workflow import posterior as run_posterior

    result = FitResult.load(fit_json)
    src = data or Path(result.data.get("path", ""))
    measurement = load(src, format, parse_options(option))
    check_data(result, measurement)
    result, png = run_posterior(result, measurement, fit_json.parent, stem_of(fit_json), settings,
                                progress=err.is_terminal)
    err.print(f"wrote {png}")
    atomic.write_text(fit_json, result.dumps())
    out.print(result.report(), highlight=False, markup=False, soft_wrap=True)
    err.print(f"updated {fit_json}")
    stem = stem_of(fit_json)
    if (fit_json.parent / f"{stem}.report.html").exists():  # a report beside the fit would be stale
        from .presets import identifier
        from .report import build_report

        presets = sorted(p for p in fit_json.parent.glob(identifier(stem) + "*") if p.is_file())
        rep = build_report(result, measurement, fit_json.parent, stem, presets=presets)
        err.print(f"updated {rep.html} (with the posterior)")


@app.command("report")
def report_cmd(fit_json: Path = typer.Argument(..., help="A NAME.fit.json written by `brdf-fit fit`."),
               data: Optional[Path] = typer.Option(None, "--data", "-d", help="The measurement the fit was made on "
                                                   "(default: the path recorded in the fit; without it, the "
                                                   "pictures show the fit only)."),
               out_dir: Optional[Path] = typer.Option(None, "--out", "-o", help="Folder for the report "
                                                      "(default: beside FIT.json)."),
               size: int = typer.Option(256, "--size", min=32, max=4096, help="Lit-sphere size in pixels."),
               lights: str = typer.Option("key", "--lights", help="key (one directional light) or studio "
                                          "(three lights)."),
               format: Optional[str] = FormatOpt, option: Optional[list[str]] = OptionOpt):
    """Write a self-contained HTML report for a saved fit: parameter table with uncertainties,
    metrics, conventions, warnings, in-plane polar plots (linear and log), theta_h x theta_d maps of
    data, fit and error (gridded data), lit spheres of data and fit (PNG and linear EXR) and the
    posterior's corner plot when there is one. Open NAME.report.html in a browser."""
    from .fit import FitResult
    from .io import load
    from .report import build_report
    from .report.figures import LIGHTS
    from .runtime.naming import stem_of
    from .uncertainty import check_data

    if lights not in LIGHTS:
        raise FitterError(f"--lights must be one of {', '.join(LIGHTS)}, not '{lights}'")
    result = FitResult.load(fit_json)
    src = data or (Path(result.data["path"]) if result.data.get("path") else None)
    measurement = None
    if src is not None and (data is not None or src.exists()):
        measurement = load(src, format, parse_options(option))
        from .spectral import is_spectral

        if not is_spectral(measurement):
            check_data(result, measurement)
    else:
        err.print(f"note: the fit's data ({src}) is not here; pass --data to compare against it")
    target = out_dir or fit_json.parent
    stem = stem_of(fit_json)
    from .presets import identifier

    ident = identifier(stem)  # presets are named after the shader identifier
    presets = sorted(p for p in Path(target).glob(ident + "*") if p.is_file())
    rep = build_report(result, measurement, target, stem, presets=presets, size=size, lights=lights)
    for p in [*rep.images.values(), *rep.exr, rep.html]:
        out.print(f"wrote {p}")


@app.command()
def export(fit_json: Path = typer.Argument(..., help="A NAME.fit.json written by `brdf-fit fit`."),
           format: str = typer.Option("json", "--format", "-f", metavar="FORMATS",
                                      help="Comma-separated: vex, rsl, osl, mtlx, mitsuba, json, merl, openpbr, "
                                           "stdsurface, usd, gltf, mitsuba-principled (see `brdf-fit "
                                           "formats --presets`)."),
           out_dir: Optional[Path] = typer.Option(None, "--out", "-o", help="Folder for the preset files "
                                                  "(default: the fit's own folder, where `fit --export` writes them)."),
           name: Optional[str] = typer.Option(None, "--name", "-n", help="Material name (default: the fit's).")):
    """Write renderer presets from a saved fit: the seed's VEX/RSL shaders' parameters and
    self-contained shaders, OSL, MaterialX, Mitsuba 3 XML, JSON, the fitted model as a MERL table, or
    the uber-shaders artists set (OpenPBR, Standard Surface, UsdPreviewSurface, glTF 2.0, Mitsuba
    principled) with their own parameters fitted.
    Every file states its conventions and, where the target cannot express the fit exactly, the
    error of the best approximation."""
    from .fit import FitResult
    from .presets import export as write_presets
    from .presets import parse_formats
    from .runtime.naming import stem_of, writable_folder

    parse_formats(format)
    result = FitResult.load(fit_json)
    target = writable_folder(out_dir or fit_json.parent)
    for p in write_presets(result, format, target, name or stem_of(fit_json)):
        out.print(f"wrote {p}")
    _print_fidelity(result, format, name or stem_of(fit_json))


class _BatchProgress:
    """Overall bar plus one row per running task (rich), or nothing when not on a terminal."""

    def __init__(self, console):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        self.console = console
        self.p = Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                          TimeElapsedColumn(), console=console, transient=False)
        self.rows = {}

    def start(self, total, done):
        self.p.start()
        self.all = self.p.add_task("[bold]all fits", total=total, completed=done)

    def begin(self, name):
        self.rows[name] = self.p.add_task(f"  {name}", total=1)

    def end(self, name, outcome):
        row = self.rows.pop(name, None)
        if row is not None:
            self.p.remove_task(row)
        self.p.advance(self.all)
        mark = "[green]done[/]" if outcome["status"] == "done" else "[red]failed[/]"
        self.p.console.print(f"{mark} {name} ({outcome.get('seconds', 0):.1f} s)"
                             + (f": {escape(outcome['message'])}" if outcome.get("message") else ""),
                             highlight=False)

    def stop(self):
        self.p.stop()


@app.command()
def batch(job_file: Optional[Path] = typer.Argument(None, help="A batch job YAML (see configs/)."),
          workers: Optional[int] = typer.Option(None, "--workers", "-w", min=1,
                                                help="Parallel fits (default: the job's, else the cores)."),
          scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Run on a Dask cluster at this "
                                                  "address (tcp://host:8786); the workers need the package "
                                                  "installed and the job's folders visible."),
          resume: bool = typer.Option(True, "--resume/--force", help="Skip fits whose input and settings are "
                                      "unchanged since they finished (default), or recompute everything."),
          dry_run: bool = typer.Option(False, "--dry-run", help="Validate the job and list what would run."),
          schema: bool = typer.Option(False, "--schema", help="Print the job file's JSON schema and exit.")):
    """Run a batch job: many inputs (paths or globs), model sweeps ranked by AIC/BIC, presets and
    reports, on local processes or a Dask cluster. Each finished fit is written atomically and
    recorded in OUT/manifest.json, so a rerun resumes; one bad input fails alone (listed in the
    summary, exit code 1); Ctrl-C stops cleanly and keeps what finished.

    Example: brdf-fit batch configs/demo.yaml
    """
    from .batch import json_schema, load_job, run_job

    if schema:
        out.print_json(json.dumps(json_schema()))
        return
    if job_file is None:
        raise FitterError("give a job file (brdf-fit batch JOB.yaml), or --schema")
    job = load_job(job_file)
    prog = _BatchProgress(err) if (err.is_terminal and not dry_run) else None
    summary = run_job(job, job_file, workers=workers, scheduler=scheduler, force=not resume, dry_run=dry_run,
                      progress=prog, command="brdf-fit " + " ".join(sys.argv[1:]))
    out.print(batch_table(summary, job, str(job_file), out.width))
    for note in summary.notes:
        err.print(f"note: {note}")
    n = {k: sum(1 for v in summary.status.values() if v == k) for k in set(summary.status.values())}
    err.print(", ".join(f"{v} {k}" for k, v in sorted(n.items())) + f" in {summary.seconds:.1f} s; "
              f"results in {summary.out_dir} (index.html, manifest.json)")
    if summary.interrupted:
        err.print("interrupted: finished fits are kept; run the same command again to resume")
    elif summary.aborted:
        err.print(f"[red]error:[/] {escape(summary.aborted)}", highlight=False, soft_wrap=True)
    elif summary.failures:
        err.print(f"[red]{len(summary.failures)} fit(s) failed[/] (see the table)")
    if summary.exit_code:
        raise typer.Exit(summary.exit_code)


def break_at(text: str, width: int, after: str = "+*-_") -> str:
    """``text`` on lines of at most ``width`` characters, broken after the characters in ``after``
    (a model name splits between its lobes, ``lambert+`` / ``beckmann*dielectric``, never inside a
    word); a piece longer than ``width`` is cut where it must be."""
    pieces, cur = [], ""
    for ch in text:
        cur += ch
        if ch in after:
            pieces.append(cur)
            cur = ""
    pieces.append(cur)
    lines = [""]
    for p in filter(None, pieces):
        if lines[-1] and len(lines[-1]) + len(p) > width:
            lines.append("")
        while len(lines[-1]) + len(p) > width:
            room = width - len(lines[-1])
            lines[-1] += p[:room]
            p = p[room:]
            lines.append("")
        lines[-1] += p
    return "\n".join(x for x in lines if x)


def batch_table(summary, job, title: str, width: int) -> Table:
    """The batch summary in ``width`` columns.  When every column fits at its natural width, one
    column each; otherwise the fit, its model (and a failed fit's message) share one column, one
    line each, broken between their parts (:func:`break_at`), a fit's typical error goes under its
    verdict, and ``seconds`` is the first column to go when even that is too wide."""
    from rich import box

    from .batch.runner import score_of

    rows = []
    for task in summary.tasks:
        e = summary.entries.get(task.name, {})
        st = summary.status[task.name]
        val = score_of(e, job.rank_by)
        rows.append({"fit": task.name, "model": task.settings["model"], "status": st, "verdict": e.get("verdict") or "",
                     TYPICAL: _percent(e.get("typical_error")),
                     "rank": "" if e.get("rank") is None else f"{e['rank']}{' *best*' if e.get('best') else ''}",
                     job.rank_by: "" if val is None or st in ("would run", "not run") else f"{val:.6g}",
                     "seconds": f"{e.get('seconds', 0):.1f}" if st in ("done", "failed") else "",
                     "message": e.get("message", "") if st == "failed" else ""})
    short = ["status", "verdict", TYPICAL, "rank", job.rank_by, "seconds"]

    def span(cols):  # a SIMPLE_HEAD table's width: each cell padded by one space a side, plus the rules
        def lines(r, c):  # a stacked verdict cell holds the typical error as its second line
            return [r[c], f"err {r[TYPICAL]}"] if c == "verdict" and TYPICAL not in cols else [r[c]]

        return sum(max([len(c)] + [len(x) for r in rows for x in lines(r, c)]) for c in cols) + 3 * len(cols) + 1

    wide = ["fit", "model", *short] + (["message"] if any(r["message"] for r in rows) else [])
    stacked = span(wide) > width
    if stacked:
        short.remove(TYPICAL)
    room = width - span(short) - 3  # what the stacked column gets
    if stacked and room < 24:
        short.remove("seconds")  # the footer has the total
        room = width - span(short) - 3
    room = max(room, 16)
    cols = ["fit / model" if stacked else "fit", *([] if stacked else ["model"]), *short,
            *([] if stacked else wide[len(short) + 2:])]  # the message, where a fit failed
    t = Table(title=title, box=box.SIMPLE_HEAD)  # no vertical rules: the columns need the room
    for c in cols:
        t.add_column(c, overflow="fold", no_wrap=c in short, max_width=room if stacked and c == "fit / model" else None)
    for r in rows:
        colour = {"done": "green", "cached": "cyan", "up to date": "cyan", "failed": "red"}.get(r["status"], "yellow")
        gcol = {"good": "green", "questionable": "yellow", "inadequate": "red"}.get(r["verdict"], "white")
        cells = {"status": f"[{colour}]{r['status']}[/]", "verdict": f"[{gcol}]{escape(r['verdict'])}[/]"}
        if stacked:
            if r[TYPICAL]:
                cells["verdict"] += f"\n[dim]err {escape(r[TYPICAL])}[/]"
            name = escape(break_at(r["fit"], room)) + "\n[dim]" + escape(break_at(r["model"], room)) + "[/]"
            if r["message"]:
                name += f"\n[red]{escape(r['message'])}[/]"
            cells["fit / model"] = name
        t.add_row(*(cells.get(c, escape(r.get(c, ""))) for c in cols))
    return t


@app.command()
def ior(path: Path = typer.Argument(..., help="A refractiveindex.info YAML file (or any n, k table it can read)."),
        space: str = SpaceOpt, illuminant: str = IlluminantOpt, observer: str = ObserverOpt,
        adaptation: str = AdaptOpt,
        method: str = typer.Option("reflectance", "--method", help="reflectance (default: fit eta, k to the "
                                   "spectrally reduced Fresnel reflectance), spectral-nk (reduce the n, k spectra "
                                   "themselves with the settings given), or renderer-table (spectral-nk under "
                                   "illuminant E, CIE 1931 2 deg, no adaptation, linear sRGB: how Mitsuba 3 and "
                                   "Tungsten make their RGB conductor tables)."),
        gamut: str = typer.Option("clip", "--gamut", help="Reflectance no Fresnel term reaches (e.g. gold's red "
                                  "in linear sRGB): clip (default: only the out-of-gamut channels), map "
                                  "(desaturate every channel), or error. The Delta E 2000 of each is shown."),
        export_formats: str = typer.Option("json", "--export", "-e", metavar="FORMATS",
                                           help="Presets to write: json, mitsuba, mtlx, osl, vex, rsl."),
        out_dir: Path = typer.Option(Path("presets"), "--out", "-o", help="Folder for the preset files."),
        name: Optional[str] = typer.Option(None, "--name", "-n", help="Material name (default: the file's)."),
        json_out: bool = typer.Option(False, "--json", help="Print the result JSON instead of the report.")):
    """Per-channel RGB eta and k from measured optical constants n(lambda), k(lambda).

    The exact spectral Fresnel reflectance is reduced to the working space and eta_c, k_c are
    fitted to each channel's curve over all angles (normal incidence exact); the n, k spectra
    reduced directly (the renderer-table way) are shown beside it with their colour error.
    Out-of-gamut colours are detected and handled by --gamut, never hidden.

    Example: brdf-fit ior ../shared/data/refractiveindex_info/Au_Johnson.yml --space ACEScg -e json,mitsuba
    """
    from .io import load_optical_constants
    from .ior import reduce_optical_constants
    from .presets import parse_formats
    from .presets.smooth import IOR_PRESETS, export_ior
    from .runtime.naming import stem_of

    parse_formats(export_formats, IOR_PRESETS)
    res = reduce_optical_constants(load_optical_constants(path),
                                   colour_settings(space, illuminant, observer, adaptation), method, gamut)
    if json_out:
        out.print_json(dumps_strict(res.to_json()))
    else:
        out.print(res.report(), highlight=False, markup=False, soft_wrap=True)
    for p in export_ior(res, export_formats, out_dir, name or stem_of(path)):
        err.print(f"wrote {p}")


@app.command()
def convert(src: Path = typer.Argument(..., help="A measurement file, or a NAME.fit.json to tabulate."),
            dst: Path = typer.Argument(..., help="The file to write; its format from --to or its suffix."),
            to: Optional[str] = typer.Option(None, "--to", "-t",
                                             help="Output format: merl, table, alta, exr, utia, rgl."),
            format: Optional[str] = FormatOpt, option: Optional[list[str]] = OptionOpt):
    """Convert between the formats fitter reads and writes (ALTA's data2data and brdf2brdf), or tabulate a fitted model.

    A measurement keeps its samples: MERL to the CSV table or ALTA text, a table to ALTA, an EXR slice to a table. An RGL .bsdf keeps its stored samples, and is evaluated at the MERL bins or the UTIA angles where the target is one of those grids. A fit (NAME.fit.json) is tabulated at the MERL bin centres (merl, table, alta), on a 90 x 90 theta_h x theta_d slice at phi_d = 90 deg (exr), at the UTIA database's angles (utia, .bin), or into an RGL .bsdf that Mitsuba 3's measured plugin renders (rgl; a MERL table can be tabulated so too). The output is written atomically; the same refusals as the loaders apply.

    Example: brdf-fit convert data/gold-ggx.binary.gz gold.alta
    """  # noqa: E501
    from .io import FORMATS, detect, load, save

    out_fmt = FORMATS[to] if to else detect_output(dst)
    if out_fmt.write is None:
        writable = ", ".join(n for n, f in FORMATS.items() if f.write is not None)
        raise FitterError(f"format '{out_fmt.name}' cannot be written (writable: {writable})")
    if str(src).endswith(".fit.json"):
        from .fit import FitResult

        result = FitResult.load(src)
        if out_fmt.name == "rgl":
            from .io.rgl import write_function

            write_function(dst, result.eval, description=f"{result.model} fitted by fitter to {src}")
            err.print(f"wrote {dst} (rgl, {result.model} tabulated)")
            return
        from .synthetic import tabulate

        m = tabulate(result, out_fmt.name if out_fmt.name in ("exr", "utia") else "merl")
    else:
        options = parse_options(option)
        src_fmt = FORMATS[format] if format else detect(src)
        if "layout" in src_fmt.options and out_fmt.name in ("merl", "utia"):
            options.setdefault("layout", out_fmt.name)  # a gridded target: resample onto its grid
        m = load(src, src_fmt.name, options)
    save(m, dst, out_fmt.name)
    err.print(f"wrote {dst} ({out_fmt.name}, {m.n_valid:,} samples)")


def detect_output(dst: Path):
    """The writable format whose suffix ``dst`` ends with (longest suffix first: .binary.gz)."""
    from .io import FORMATS

    name = dst.name.lower()
    hits = sorted(((sfx, f) for _, f in FORMATS.items() if f.write is not None for sfx in f.suffixes
                   if name.endswith(sfx)), key=lambda t: -len(t[0]))
    if not hits:
        writable = ", ".join(f"{n} ({' '.join(f.suffixes)})" for n, f in FORMATS.items() if f.write is not None)
        raise FitterError(f"{dst}: no writable format has this suffix; give --to (writable: {writable})")
    return hits[0][1]


@app.command()
def models():
    """List the lobes and Fresnel terms a model spec can combine, with their parameters."""
    from .models import FRESNEL, LOBE_REGISTRY

    t = Table(*(Column(c, overflow="fold") for c in ("lobe", "formula (rho, 1/sr)", "parameters", "reciprocal")))
    for name, factory in LOBE_REGISTRY.items():
        lobe = factory()
        t.add_row(name, lobe.formula, ", ".join(p.name for p in lobe.params()), "yes" if lobe.reciprocal else "no")
    out.print(t)
    t = Table(*(Column(c, overflow="fold") for c in ("Fresnel term (after *)", "formula", "parameters")))
    for name, cls in FRESNEL.items():
        term = cls()
        t.add_row(name, term.formula, ", ".join(p.name for p in term.params()))
    out.print(t)
    out.print("Compose with + and *: lambert+ggx*fresnel, lambert+blinn-phong*fresnel, "
              "lambert+ggx*fresnel+ggx*fresnel (two lobes: parameters spec1.*, spec2.*).")


@app.command()
def formats(presets: bool = typer.Option(False, "--presets",
                                         help="List the preset formats --export takes instead, with the files "
                                              "each writes and what it expresses exactly.")):
    """List the input formats, their suffixes and reader options (--presets: the preset formats)."""
    if presets:
        from .presets import PRESETS

        t = Table(*(Column(c, overflow="fold", no_wrap=c == "name") for c in ("name", "target", "exact for")))
        for name, p in PRESETS.items():
            t.add_row(name, p.description, p.exact)
        out.print(t)
        out.print("Where a target cannot express the fit, its own parameters are fitted to the fitted model "
                  "and the file, the terminal and the JSON state the relative RMS error.")
        return
    from .io import FORMATS

    t = Table(*(Column(c, overflow="fold", no_wrap=c in ("name", "options")) for c in
                ("name", "suffixes", "reads", "writes", "options")))
    for name, f in FORMATS.items():
        t.add_row(name, " ".join(f.suffixes), f.description, "yes" if f.write else "no",
                  "\n".join(f.options) or "-")  # one per line: names never split
    out.print(t)


@app.callback()
def _options(cache_dir: Optional[Path] = typer.Option(
        None, "--cache-dir", metavar="DIR",
        help="Folder for compiled solvers, shared by every later run (default: $FITTER_CACHE_DIR, else the "
             "user cache folder; 'off' compiles afresh each time). See `brdf-fit cache info`.")):
    """The options every command shares."""
    from .runtime.cache import ENV

    if cache_dir is not None:
        os.environ[ENV] = str(cache_dir)  # this process and the batch workers it starts


cache_app = typer.Typer(help="The compilation cache: fits compile their solvers once per machine and load "
                             "them from here afterwards.", no_args_is_help=True)
app.add_typer(cache_app, name="cache")


@cache_app.command("info")
def cache_info(json_out: bool = typer.Option(False, "--json", help="Print JSON for machines.")):
    """Where the cache is, and how many entries and bytes each release holds."""
    from .runtime.cache import info as cache_summary

    s = cache_summary()
    if json_out:
        out.print_json(dumps_strict(s))
        return
    if not s["enabled"]:
        out.print(f"the compilation cache is off (${s['env']} is set to off)")
        return
    out.print(f"cache folder [bold]{escape(s['location'])}[/]  ({s['entries']} JAX cache entries and {s['traced']} "
              f"stored programs for this release; {s['bytes'] / 1e6:.1f} MB in all)", highlight=False)
    t = Table("release", "JAX entries", "programs", "MB")
    for name, v in s["versions"].items():
        t.add_row(escape(name), str(v["entries"]), str(v["traced"]), f"{v['bytes'] / 1e6:.1f}")
    if s["versions"]:
        out.print(t)


@cache_app.command("clear")
def cache_clear(old: bool = typer.Option(False, "--old", help="Keep this release's entries; drop older ones.")):
    """Delete the cached executables (the next fit compiles again, then caches): only the release
    folders fitter made, which carry its marker file; nothing else in the folder is touched."""
    from .runtime.cache import clear, root

    removed, failed = clear(old_only=old)
    n = len(removed)
    err.print(f"removed {n} release folder{'s' if n != 1 else ''} from {escape(str(root()))}", highlight=False,
              soft_wrap=True)
    if failed:  # the filesystem refused (a read-only mount): exit 1, as for a full disk
        err.print(f"[red]error:[/] {escape('; '.join(failed))}", highlight=False, soft_wrap=True)
        raise typer.Exit(1)


def _click_kind(e: BaseException) -> str | None:
    """``"usage"`` for a click usage error (bad option, missing argument, unknown command, bad
    value), ``"abort"`` for an abort, else None: by the classes' names in the exception's MRO, so
    both click and the copy typer vendors are recognised."""
    names = {c.__name__ for c in type(e).__mro__}
    if "Abort" in names:
        return "abort"
    if names & {"UsageError", "ClickException"} and hasattr(e, "format_message"):
        return "usage"
    return None


def main(argv=None):
    """Entry point: one-line errors and exit code 2 for bad input, never a traceback."""
    from .runtime import cache

    cache.own_process()  # the command's process is fitter's: JAX's cache may be pointed at fitter's folder
    try:
        rc = app(args=argv, standalone_mode=False)
        if isinstance(rc, int) and rc:
            sys.exit(rc)
    except FitterError as e:
        err.print(f"[red]error:[/] {escape(str(e))}", highlight=False, soft_wrap=True)
        sys.exit(e.exit_code)
    except KeyboardInterrupt:
        err.print("interrupted")
        sys.exit(130)
    except SystemExit:
        raise
    except OSError as e:  # the filesystem (a full disk, a folder removed underneath): one line, not a traceback
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        err.print(f"[red]error:[/] {escape(where)}{escape(e.strerror or str(e))}", highlight=False, soft_wrap=True)
        sys.exit(1)
    except Exception as e:  # usage errors from click, or from the copy of click typer carries
        kind = _click_kind(e)
        if kind == "usage":
            ctx = getattr(e, "ctx", None)
            where = f" (see `{ctx.command_path} --help`)" if ctx is not None and getattr(ctx, "command_path", None) \
                else " (see `brdf-fit --help`)"
            message = e.format_message()  # pyright: ignore[reportAttributeAccessIssue]  (a click exception)
            err.print(f"[red]error:[/] {escape(message)}{escape(where)}", highlight=False, soft_wrap=True)
            sys.exit(2)
        if kind == "abort":
            sys.exit(130)
        if os.environ.get("FITTER_DEBUG"):
            raise
        err.print(f"[red]internal error:[/] {type(e).__name__}: {escape(str(e))} (set FITTER_DEBUG=1 for the "
                  "traceback, and please report it)", highlight=False, soft_wrap=True)
        sys.exit(1)


def run() -> None:
    """The ``brdf-fit`` command: :func:`main`, then, once the exit handlers have run, a quick exit
    without the interpreter's teardown (:mod:`fitter.runtime.teardown`); a process with other threads still
    running (none of fitter's commands leaves one) exits the normal way."""
    try:
        main()
        code = 0
    except SystemExit as e:
        if e.code is not None and not isinstance(e.code, int):
            raise
        code = e.code or 0
    import atexit

    from .runtime.teardown import leave, others_running

    if others_running():
        sys.exit(code)
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    atexit._run_exitfuncs()  # logging's flush, dask's and jax's own handlers: all still run
    leave(code)


if __name__ == "__main__":
    run()
