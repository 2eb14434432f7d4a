"""The ``groundrisk`` command line: serve, worker, db, user, token, backup, restore, predict, evaluate, report, train,
export, quantize, export-labels, retrain.

Errors with an input file print one line naming the file, the other files are still processed, and
the exit code is 2. Heavy imports (torch, the web stack) happen inside the subcommand that needs them.
"""

from __future__ import annotations

import argparse
import json
import sys
from contextlib import contextmanager
from pathlib import Path

from app.ml.model_card import ARCHITECTURES, LITE_ARCHITECTURES

EXIT_INPUT_ERROR = 2


class InputError(ValueError):
    """A bad command-line value; main() prints it as one line and exits with 2."""


def _err(msg: str) -> None:
    print(f"error: {msg}", file=sys.stderr)


def _progress(i: int, n: int, name: str, error: str | None, extra: str = "") -> None:
    status = f"error: {error}" if error else extra
    print(f"[{i}/{n}] {name} {status}".rstrip(), file=sys.stderr, flush=True)


def _segmenter(args):
    from app.ml.scale_policy import Budget
    from app.ml.segmenter import Segmenter
    from app.ml.shipped import resolve_model

    return Segmenter.from_path(resolve_model(args.model), threads=args.threads, backend=args.backend,
                               policy=args.policy, tile_scale=args.tile_scale, budget=Budget(max_tiles=args.max_tiles))


def _rule(args):
    from app.risk.decision import ARGMAX, default_rule, parse_rule

    if args.rule == "argmax":
        return ARGMAX
    return parse_rule(json.loads(Path(args.rule).read_text())) if args.rule else default_rule()


def _table(args):
    from app.risk.tables import default_table, load_table

    return load_table(args.risk_table) if args.risk_table else default_table()


DEFAULT_ZONE_RADIUS_PX = 16.0


def _zone_params(args):
    """ZoneParams from the --zone-* flags; bad values raise :class:`InputError`."""
    try:
        return _parse_zone_params(args)
    except ValueError as exc:
        raise InputError(f"landing zones: {exc}") from exc


def _parse_zone_params(args):
    """ZoneParams from the --zone-* flags (radius in metres needs a ground scale, else pixels are used)."""
    from app.risk.zones import ZoneParams

    radius_px = args.zone_radius_px
    if radius_px is None and args.zone_radius_m is None:
        radius_px = DEFAULT_ZONE_RADIUS_PX
    return ZoneParams(max_level=args.zone_level, radius_px=radius_px, radius_m=args.zone_radius_m,
                      top_n=args.zone_top)


def _scale_for(args, path: Path, width: int, height: int):
    """Ground scale of one image: --gsd-cm, else --altitude-m/--focal-mm/--sensor-width-mm over the file's EXIF."""
    from app.imaging import read_exif
    from app.risk.scale import scale_from_metadata

    try:
        exif = read_exif(path.read_bytes())
    except OSError:
        exif = {}
    manual = {"altitude_agl_m": args.altitude_m, "focal_length_mm": args.focal_mm,
              "sensor_width_mm": args.sensor_width_mm,
              "metres_per_pixel": args.gsd_cm / 100 if args.gsd_cm is not None else None}
    return scale_from_metadata(exif, {k: v for k, v in manual.items() if v is not None},
                               image_width_px=width, image_height_px=height)


def cmd_predict(args) -> int:
    from app.imaging import ImageError, read_image
    from app.prediction import assess, landing_zones, summary, write_outputs
    from app.risk.buffers import buffers_by_name

    buffers = buffers_by_name(args.buffers)
    zone_params = _zone_params(args)
    segmenter, table, rule = _segmenter(args), _table(args), _rule(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    failed = 0
    stems: set[str] = set()
    for i, name in enumerate(args.images, 1):
        path = Path(name)
        try:
            image = read_image(path)
        except ImageError as exc:
            failed += 1
            _progress(i, len(args.images), path.name, str(exc))
            continue
        stem = path.stem if path.stem not in stems else f"{path.stem}-{i}"
        stems.add(stem)
        scale = _scale_for(args, path, image.shape[1], image.shape[0])
        result = assess(image, segmenter, table, scale, rule, buffers)
        info = summary(result, segmenter, table, str(path))
        try:
            info.update(landing_zones(result, zone_params, scale))
        except ValueError as exc:  # e.g. --zone-radius-m without any ground scale
            failed += 1
            _progress(i, len(args.images), path.name, f"landing zones: {exc}")
            info.update({"landing_zones": [], "landing_zone_search": {"error": str(exc)}})
        write_outputs(image, result, out, stem, info, alpha=args.alpha)
        total = sum(result.timings_ms.values())
        _progress(i, len(args.images), path.name, None, f"ok {total:.0f} ms, max level {info['max_level']}")
    return EXIT_INPUT_ERROR if failed else 0


def cmd_evaluate(args) -> int:
    from app.evaluation import (
        decision_curve_rules,
        evaluate,
        find_pairs,
        format_summary,
        report,
        rule_report,
        write_plots,
    )

    images, labels = Path(args.images), Path(args.labels)
    for d in (images, labels):
        if not d.is_dir():
            _err(f"{d}: not a directory")
            return EXIT_INPUT_ERROR
    stems = None
    if args.split:
        stems = [s.strip() for s in Path(args.split).read_text().splitlines() if s.strip()]
    pairs = find_pairs(images, labels, stems)
    if args.limit:
        pairs = pairs[: args.limit]
    if not pairs:
        _err(f"no image in {images} has a label of the same stem in {labels}")
        return EXIT_INPUT_ERROR
    zone_params = _zone_params(args)
    segmenter, table, rule = _segmenter(args), _table(args), _rule(args)
    curve = decision_curve_rules() if args.decision_curve else []
    state = evaluate(pairs, segmenter, on_progress=lambda i, n, name, e: _progress(i, n, name, e),
                     table=table, zone_params=zone_params,
                     scale_for=lambda path, w, h: _scale_for(args, path, w, h), rules=[rule, *curve])
    if not state.images:
        _err("no image could be evaluated")
        return EXIT_INPUT_ERROR
    result = report(state, table, segmenter)
    result["decision"] = rule_report(state, [rule])[0]
    if curve:
        result["decision_curve"] = rule_report(state, curve)
    print(format_summary(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    if args.plots:
        write_plots(result, Path(args.plots))
    if args.write_card:
        from app.ml.model_card import write_card_section

        write_card_section(segmenter.model_path, "metrics", result)
    return EXIT_INPUT_ERROR if state.errors else 0


def cmd_train(args) -> int:
    from app.training.train import TrainConfig, train

    cfg = TrainConfig(
        data_root=args.data, train_split=args.train_split, val_split=args.val_split, out_dir=args.out,
        arch=args.arch, pretrained=args.pretrained if args.pretrained else args.arch in LITE_ARCHITECTURES,
        input_w=args.width, input_h=args.height, crop=args.crop, batch=args.batch, lr=args.lr,
        epochs=args.epochs, max_minutes=args.max_minutes, threads=args.threads, bf16=not args.fp32,
        seed=args.seed, resume=args.resume, limit_train=args.limit_train, limit_val=args.limit_val,
        dice_weight=args.dice_weight, rare_prob=args.rare_prob, class_weight_power=args.class_weight_power,
        mosaic_prob=args.mosaic_prob, init_from=args.init_from,
    )
    result = train(cfg)
    best = result["best"] or {}
    print(json.dumps({"epochs": result["epochs"], "minutes": result["minutes"],
                      "best_class_miou": best.get("classes", {}).get("miou"),
                      "best_risk_miou": best.get("risk", {}).get("miou"), "out": args.out}))
    return 0


def cmd_calibrate(args) -> int:
    from app.evaluation import calibrate, find_pairs
    from app.ml.model_card import load_card, write_card_section
    from app.ml.segmenter import Segmenter
    from app.risk.plots import plot_reliability

    data = Path(args.data)
    split = data / args.split
    if not split.is_file():
        raise InputError(f"{split}: no split to calibrate on")
    pairs = find_pairs(data / "images", data / "labels", split.read_text().split())
    if not pairs:
        raise InputError(f"no labelled images of {split} under {data}")
    segmenter = Segmenter.from_path(args.model, threads=args.threads)
    result = calibrate(pairs, segmenter, args.pixels, on_progress=lambda i, n, name, e: _progress(i, n, name, e))
    result["split"] = split.name
    write_card_section(args.model, "calibration", result)
    card = load_card(args.model)
    if args.plot:
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_reliability({"ece": result["ece_before"], "bins": result["bins_before"]},
                         {"ece": result["ece_after"], "bins": result["bins_after"]}, args.plot,
                         f"{card.name}: {result['pixels']} {split.name} pixels, T = {result['temperature']:g}")
    print(json.dumps({k: result[k] for k in ("temperature", "ece_before", "ece_after", "pixels")}))
    return 0


def cmd_export(args) -> int:
    from app.imaging import read_image
    from app.training.export import export_checkpoint

    samples = [read_image(p) for p in args.sample] if args.sample else []
    metrics = json.loads(Path(args.metrics).read_text()) if args.metrics else None
    gsd = json.loads(Path(args.gsd_estimate).read_text()) if args.gsd_estimate else None
    card, check = export_checkpoint(args.checkpoint, args.out, args.name, args.version, samples, metrics, gsd)
    print(json.dumps({"onnx": str(args.out), "sha256": card.sha256, "parity": check}))
    if samples and check["argmax_agreement"] < 0.999:
        _err(f"ONNX Runtime and torch disagree on {1 - check['argmax_agreement']:.2%} of pixels")
        return 1
    return 0


def cmd_quantize(args) -> int:
    from app.imaging import read_image
    from app.ml.model_card import load_card
    from app.training.quantize import quantize_int8

    if Path(args.out).resolve().parent != Path(args.model).resolve().parent:
        raise InputError(f"--out must be in {Path(args.model).parent}: the int8 card names the float model beside it")
    data = Path(args.data)
    split = data / "train.txt"
    if not split.is_file():
        raise InputError(f"{split}: no train split to calibrate on")
    stems = split.read_text().split()[: args.calibration]
    images = [read_image(data / "images" / f"{s}.jpg") for s in stems]
    metrics = json.loads(Path(args.metrics).read_text()) if args.metrics else None
    out = quantize_int8(args.model, args.out, images, metrics)
    print(json.dumps({"onnx": str(out), "sha256": load_card(out).sha256, "calibration_images": len(images)}))
    return 0


def cmd_serve(args) -> int:
    from app.config import Settings
    from app.main import run_server

    run_server(Settings.from_env(host=args.host, port=args.port, data_dir=args.data_dir))
    return 0


def cmd_worker(args) -> int:
    from app.config import Settings
    from app.tasks import run_worker

    run_worker(Settings.from_env(data_dir=args.data_dir, worker_concurrency=args.concurrency))
    return 0


def cmd_db(args) -> int:
    from app.config import Settings
    from app.db import upgrade

    settings = Settings.from_env(data_dir=args.data_dir)
    upgrade(settings.database_url, files_dir=settings.files_dir)
    print(f"database at {settings.database_url} is up to date")
    return 0


def cmd_audit(args) -> int:
    from app.services import audit

    with _db_session(args) as (session, _):
        result = audit.verify_chain(session)
    if not result["ok"]:
        _err(f"audit trail broken at event {result['broken_at']}: {result['reason']}")
        return 1
    print(f"audit trail intact: {result['chained']} chained events verified"
          + (f" ({result['legacy']} older events from before the chain)" if result["legacy"] else ""))
    return 0


def cmd_report(args) -> int:
    from app.reporting import write_report
    from app.services import reports
    from app.services.signing import Signer
    from app.storage import Storage

    with _db_session(args, model=args.model) as (session, settings):
        report = reports.gather(session, Storage(settings.files_dir), args.flight, media_ids=args.media,
                                table_id=args.table, model_card=reports.installed_card(settings))
        report = Signer(settings.data_dir / "signing").sign(report)
        paths = write_report(report, Path(args.out))
        reports.record_issued_pdf(session, report, paths["pdf"].read_bytes(), actor="cli")
    print(json.dumps({k: str(v) for k, v in paths.items()}))
    return 0


def _read_password(prompt: str = "password: ") -> str:
    """From stdin when piped (one line), else an interactive prompt asked twice."""
    import getpass

    if not sys.stdin.isatty():
        return sys.stdin.readline().rstrip("\n")
    first = getpass.getpass(prompt)
    if getpass.getpass("again: ") != first:
        raise ValueError("the passwords differ")
    return first


@contextmanager
def _db_session(args, **overrides):
    """(session, settings) on the migrated database of ``--data-dir``/``$GROUNDRISK_*`` (settings ``overrides``
    from other flags); a service error (a bad id, a conflict) becomes an :class:`InputError`: one line, exit 2."""
    from app.config import Settings
    from app.db import make_engine, make_session_factory, upgrade
    from app.services.errors import ServiceError

    settings = Settings.from_env(data_dir=args.data_dir, **overrides)
    upgrade(settings.database_url, files_dir=settings.files_dir)
    engine = make_engine(settings.database_url)
    try:
        with make_session_factory(engine)() as session:
            yield session, settings
    except ServiceError as exc:
        raise InputError(exc.detail) from exc
    finally:
        engine.dispose()


def cmd_user(args) -> int:
    from app.services import accounts

    if args.action == "create":
        try:
            password = _read_password()
        except ValueError as exc:
            raise InputError(str(exc)) from exc
    with _db_session(args) as (session, _):
        if args.action == "list":
            for u in accounts.list_users(session):
                print(f"{u.username}\t{u.role}\t{'disabled' if u.disabled else 'enabled'}")
            return 0
        if args.action == "create":
            if not args.name or not args.role:
                raise InputError("user create NAME --role ROLE")
            user = accounts.create_user(session, username=args.name, role=args.role, password=password)
            print(f"created user {user.username} ({user.role})")
            return 0
        user = _user(session, args.name)
        accounts.set_disabled(session, user, args.action == "disable", actor="cli")
        print(f"{args.action}d user {user.username}" + (": its sessions ended, its tokens revoked"
                                                        if args.action == "disable" else ""))
    return 0


def _user(session, name: str | None):
    from app.services import accounts

    user = accounts.get_user(session, name or "")
    if user is None:
        raise InputError(f"no user {name!r} (create it with `groundrisk user create {name} --role ROLE`)")
    return user


def cmd_token(args) -> int:
    from app.services import accounts

    with _db_session(args) as (session, _):
        if args.action == "create":
            print(accounts.create_token(session, user=_user(session, args.name), name=args.label or "cli",
                                        days=args.days, actor="cli"))
        elif args.action == "list":
            user = _user(session, args.name) if args.name else None
            for t in accounts.list_tokens(session, user):
                p = accounts.public_token(t)
                state = "active" if p.active else ("revoked" if p.revoked_at else "expired")
                until = p.expires_at.isoformat(timespec="minutes") if p.expires_at else "never"
                print(f"{p.id}\t{p.username}\t{p.name}\t{state}\texpires {until}")
        else:
            if not (args.name or "").isdigit():
                raise InputError("token revoke ID (the id from `groundrisk token list`)")
            row = accounts.revoke_token(session, int(args.name), by=None)
            print(f"revoked token {row.id} of {row.user.username}")
    return 0


def cmd_backup(args) -> int:
    from app.config import Settings
    from app.services.backup import BackupError, backup

    settings = Settings.from_env(data_dir=args.data_dir)
    try:
        manifest = backup(settings.database_url, settings.files_dir, Path(args.out))
    except BackupError as exc:
        _err(str(exc))
        return EXIT_INPUT_ERROR
    print(f"backed up the database and {manifest['files']} files ({manifest['bytes'] / 1e6:.1f} MB) to {args.out}")
    return 0


def cmd_restore(args) -> int:
    from app.config import Settings
    from app.services.backup import BackupError, restore

    settings = Settings.from_env(data_dir=args.data_dir)
    try:
        manifest = restore(Path(args.file), settings.database_url, settings.data_dir, settings.files_dir, args.force)
    except BackupError as exc:
        _err(str(exc))
        return EXIT_INPUT_ERROR
    print(f"restored {args.file} ({manifest.get('files', '?')} files, {manifest.get('models', 0)} model files, made "
          f"{manifest.get('created', '?')})")
    if manifest["missing"]:
        _err(f"{len(manifest['missing'])} files the database names are missing: "
             + "; ".join(manifest["missing"][:10]) + (" ..." if len(manifest["missing"]) > 10 else ""))
        return 1
    print("check: every file the database names is present")
    return 0


def cmd_export_labels(args) -> int:
    from app.services import exports
    from app.storage import Storage

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    try:
        with _db_session(args) as (session, settings), partial.open("wb") as f:
            manifest = exports.write_zip(f, session, Storage(settings.files_dir), args.flight)
        partial.replace(out)
    finally:
        partial.unlink(missing_ok=True)
    print(json.dumps({"out": str(out), "labels": manifest["count"], "bytes": out.stat().st_size}))
    return 0


def cmd_retrain(args) -> int:
    from app.services import model_versions
    from app.services.predictions import ModelHandle
    from app.services.retraining import RetrainOptions, format_comparison, retrain
    from app.storage import Storage

    with _db_session(args) as (session, settings):
        model_versions.sync(session, ModelHandle.load(settings))
        opts = RetrainOptions(out_dir=Path(args.out), data_root=args.data, epochs=args.epochs,
                              max_minutes=args.max_minutes, input_w=args.width, input_h=args.height, crop=args.crop,
                              batch=args.batch, limit_base=args.limit_base, threads=args.threads, flight_id=args.flight)
        result = retrain(session, Storage(settings.files_dir), opts, actor=args.actor)
        if args.activate:
            model_versions.activate(session, ModelHandle(None, ""), result["model_version"], actor=args.actor)
    print(format_comparison(result["metrics"]), file=sys.stderr)
    print(json.dumps({k: result[k] for k in ("model_version", "onnx", "sha256")} | {"activated": args.activate}))
    return 0


def _model_args(p: argparse.ArgumentParser) -> None:
    from app.ml.scale_policy import DEFAULT_MAX_TILES

    p.add_argument("--model", help="ONNX model file (default: $GROUNDRISK_MODEL, else the shipped model)")
    p.add_argument("--risk-table", help="class-to-risk table JSON (default: the paper's)")
    p.add_argument("--rule", help="decision rule JSON, or 'argmax' (default: the shipped conservative rule, "
                                  "app/risk/data/decision_rule.json)")
    p.add_argument("--threads", type=int, help="inference threads (default: all cores, at most 8)")
    p.add_argument("--backend", choices=("onnxruntime", "torch"), default="onnxruntime")
    p.add_argument("--policy", choices=("auto", "downscale", "tile"), default="auto",
                   help="auto (default): with a ground scale, objects at training scale (tiled when needed), else "
                        "downscale; downscale: fit into the model's working size; tile: overlapping tiles at "
                        "--tile-scale")
    p.add_argument("--tile-scale", type=float, default=1.0, help="with --policy tile: resize factor before tiling")
    p.add_argument("--max-tiles", type=int, default=DEFAULT_MAX_TILES,
                   help=f"with --policy auto: most tiles per image (default {DEFAULT_MAX_TILES})")


def _zone_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("landing zones")
    g.add_argument("--zone-level", type=int, default=2, metavar="K",
                   help="zones hold no pixel of level >= K (default 2: only levels 0 and 1)")
    size = g.add_mutually_exclusive_group()
    size.add_argument("--zone-radius-px", type=float, metavar="R",
                      help=f"zone radius in pixels (default {DEFAULT_ZONE_RADIUS_PX:g})")
    size.add_argument("--zone-radius-m", type=float, metavar="M",
                      help="zone radius in metres on the ground (needs a ground scale: EXIF or the flags below)")
    g.add_argument("--zone-top", type=int, default=5, metavar="N", help="at most N zones per image (default 5)")
    g.add_argument("--gsd-cm", type=float, help="ground sampling distance of the images (cm per pixel); "
                   "overrides altitude and camera")
    g.add_argument("--altitude-m", type=float, help="height above ground (m); overrides EXIF GPS altitude")
    g.add_argument("--focal-mm", type=float, help="lens focal length (mm); overrides EXIF")
    g.add_argument("--sensor-width-mm", type=float, help="sensor width (mm, long side)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="groundrisk", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    from app.config import SETTINGS_HELP

    p = sub.add_parser("serve", help="run the web app", formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="settings (environment variables; flags win):\n"
                              + "\n".join(f"  {line}" for line in SETTINGS_HELP.values()))
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--data-dir", help="where the database and files live (default $GROUNDRISK_DATA_DIR or ./data)")
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("worker", help="run background jobs for servers with GROUNDRISK_QUEUE=celery (a Celery worker)")
    p.add_argument("--concurrency", type=int, help="jobs at once (default $GROUNDRISK_WORKER_CONCURRENCY or 1)")
    p.add_argument("--data-dir", help="the server's data dir, shared (default $GROUNDRISK_DATA_DIR or ./data)")
    p.set_defaults(func=cmd_worker)

    p = sub.add_parser("audit", help="audit verify: check the audit trail's hash chain (exit 1 when broken)")
    p.add_argument("action", choices=("verify",))
    p.add_argument("--data-dir")
    p.set_defaults(func=cmd_audit)

    p = sub.add_parser("db", help="database maintenance")
    p.add_argument("action", choices=("upgrade",))
    p.add_argument("--data-dir")
    p.set_defaults(func=cmd_db)

    p = sub.add_parser("predict", help="class, risk and confidence maps for images")
    p.add_argument("images", nargs="+")
    p.add_argument("--out", required=True)
    _model_args(p)
    p.add_argument("--buffers", choices=("default", "none"), default="default",
                   help="safety buffers after the decision rule: default grows people by 2 m and level 4 by 1 m "
                        "where the ground scale is known (else 16 / 8 px); none: the bare map")
    p.add_argument("--alpha", type=float, default=0.5, help="overlay opacity of the risk colours")
    _zone_args(p)
    p.set_defaults(func=cmd_predict)

    p = sub.add_parser("evaluate", help="metrics against id labels")
    p.add_argument("--images", required=True)
    p.add_argument("--labels", required=True)
    p.add_argument("--split", help="file of stems to evaluate (e.g. val.txt)")
    p.add_argument("--limit", type=int, help="only the first N pairs")
    p.add_argument("--json", help="write the metrics JSON here")
    p.add_argument("--plots", help="write confusion-matrix and IoU plots into this directory")
    p.add_argument("--write-card", action="store_true", help="store the metrics in the evaluated model's card")
    p.add_argument("--decision-curve", action="store_true",
                   help="also sweep the decision rule's level-4/5 threshold (trade-off curve in the JSON and plots)")
    _model_args(p)
    _zone_args(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("report", help="evidence report of a flight: report.html, report.pdf, report.json")
    p.add_argument("--flight", type=int, required=True, help="flight id")
    p.add_argument("--out", required=True, help="directory to write the three files into")
    p.add_argument("--media", type=int, nargs="*", help="only these media ids of the flight")
    p.add_argument("--table", type=int, help="risk table version id (default: the default table)")
    p.add_argument("--data-dir", help="where the database and files live (default $GROUNDRISK_DATA_DIR or ./data)")
    p.add_argument("--model", help="ONNX model whose card goes into the report (default: the installed one)")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("train", help="train a segmentation model (needs the [train] extra)")
    p.add_argument("--data", default="../shared/data/sdd", help="SDD root with images/, labels/, train.txt, val.txt")
    p.add_argument("--train-split")
    p.add_argument("--val-split")
    p.add_argument("--out", default="runs/train", help="checkpoints, log and summary go here")
    p.add_argument("--arch", default="lite0-segformer", choices=ARCHITECTURES)
    p.add_argument("--pretrained", help="local HF SegFormer checkpoint directory (mit-* only)")
    p.add_argument("--width", type=int, default=768, help="working width of a whole landscape image")
    p.add_argument("--height", type=int, default=512)
    p.add_argument("--crop", type=int, default=384)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=6e-4)
    p.add_argument("--epochs", type=int)
    p.add_argument("--max-minutes", type=float, default=60.0)
    p.add_argument("--threads", type=int)
    p.add_argument("--fp32", action="store_true", help="disable bf16 autocast")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument("--limit-train", type=int)
    p.add_argument("--limit-val", type=int)
    p.add_argument("--dice-weight", type=float, default=0.5)
    p.add_argument("--rare-prob", type=float, default=0.6, help="share of crops centred on rare classes")
    p.add_argument("--class-weight-power", type=float, default=0.5,
                   help="loss weights (median freq / freq) ** P; 0 gives plain cross-entropy")
    p.add_argument("--mosaic-prob", type=float, default=0.0,
                   help="share of crops from k x k mosaics of images shrunk by k (altitude augmentation)")
    p.add_argument("--init-from", help="start from an exported ONNX model's weights (its card's arch must match)")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("export", help="checkpoint -> ONNX + model card, with a torch/ORT parity check")
    p.add_argument("checkpoint")
    p.add_argument("--out", required=True, help="ONNX file to write (the card goes beside it)")
    p.add_argument("--name", default="groundrisk-lite0")
    p.add_argument("--version", default="1")
    p.add_argument("--sample", nargs="*", help="images for the parity check")
    p.add_argument("--metrics", help="metrics JSON (from evaluate) to put in the card")
    p.add_argument("--gsd-estimate", help="SDD ground-scale estimate JSON (python -m app.training.sdd_scale) for the "
                                          "card's gsd section (docs/model/sdd_gsd.json)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("calibrate", help="fit the confidence temperature on val and store it in the model card")
    p.add_argument("model", help="ONNX model with its card (the card is rewritten with a calibration section)")
    p.add_argument("--data", default="../shared/data/sdd", help="SDD root with images/, labels/ and the split")
    p.add_argument("--split", default="val.txt")
    p.add_argument("--pixels", type=int, default=20000, help="random labelled pixels per image")
    p.add_argument("--threads", type=int)
    p.add_argument("--plot", help="write the reliability diagram (PNG) here")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("quantize", help="static int8 (QDQ, per-channel) copy of an exported model, for speed")
    p.add_argument("model", help="float ONNX model with its card")
    p.add_argument("--out", required=True, help="ONNX file to write, next to the float model (its card names it)")
    p.add_argument("--data", default="../shared/data/sdd", help="SDD root: calibrates on the first train.txt images")
    p.add_argument("--calibration", type=int, default=16, help="number of calibration images")
    p.add_argument("--metrics", help="the quantised model's own metrics JSON (from evaluate) for its card")
    p.set_defaults(func=cmd_quantize)

    p = sub.add_parser("user", help="accounts: user create NAME --role ROLE (password from stdin or prompt), "
                                    "user list, user disable|enable NAME (disable ends sessions, revokes tokens)")
    p.add_argument("action", choices=("create", "list", "disable", "enable"))
    p.add_argument("name", nargs="?")
    p.add_argument("--role", choices=("admin", "analyst", "annotator", "regulator"), help="for create")
    p.add_argument("--data-dir")
    p.set_defaults(func=cmd_user)

    p = sub.add_parser("token", help="token create NAME [--days N]: print a new API token (Authorization: Bearer "
                                     "TOKEN); token list [NAME]; token revoke ID")
    p.add_argument("action", choices=("create", "list", "revoke"))
    p.add_argument("name", nargs="?", help="create/list: the user; revoke: the token id")
    p.add_argument("--label", help="what the token is for")
    p.add_argument("--days", type=int, default=90, help="lifetime in days (default 90, at most 365)")
    p.add_argument("--data-dir")
    p.set_defaults(func=cmd_token)

    p = sub.add_parser("backup", help="database + files into one .tar.gz")
    p.add_argument("--out", required=True)
    p.add_argument("--data-dir")
    p.set_defaults(func=cmd_backup)

    p = sub.add_parser("restore", help="put a backup in place (an empty data dir, or --force)")
    p.add_argument("file")
    p.add_argument("--force", action="store_true", help="replace a non-empty data dir")
    p.add_argument("--data-dir")
    p.set_defaults(func=cmd_restore)

    p = sub.add_parser("export-labels", help="accepted labels as a deterministic SDD-layout zip (+ COCO RLE JSON)")
    p.add_argument("--flight", type=int, help="one flight (default: all)")
    p.add_argument("--out", required=True, help="zip file to write")
    p.add_argument("--data-dir")
    p.set_defaults(func=cmd_export_labels)

    p = sub.add_parser("retrain", help="fine-tune the active model on accepted labels; register a new version")
    p.add_argument("--out", default="runs/retrain", help="corrections, checkpoints, the ONNX model go here")
    p.add_argument("--data", default="../shared/data/sdd", help="base SDD set (used when its split files exist)")
    p.add_argument("--flight", type=int, help="only this flight's accepted labels")
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument("--max-minutes", type=float, default=30.0)
    p.add_argument("--width", type=int, help="working width (default: the active model's)")
    p.add_argument("--height", type=int)
    p.add_argument("--crop", type=int, default=384)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--limit-base", type=int, help="only the first N base train/val images")
    p.add_argument("--threads", type=int)
    p.add_argument("--activate", action="store_true", help="make the new version active")
    p.add_argument("--actor", default="cli", help="name recorded in the audit trail")
    p.add_argument("--data-dir")
    p.set_defaults(func=cmd_retrain)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from sqlalchemy.exc import OperationalError

    from app.config import SettingsError
    from app.ml.model_card import ModelCardError
    from app.ml.shipped import ModelNotInstalled
    from app.risk.decision import DecisionRuleError
    from app.risk.tables import RiskTableError

    try:
        return args.func(args)
    except (InputError, ModelNotInstalled, ModelCardError, RiskTableError, DecisionRuleError, SettingsError) as exc:
        _err(str(exc))
        return EXIT_INPUT_ERROR
    except OperationalError as exc:  # e.g. no such database, the server is down, the login is refused
        _err(f"database: {str(exc.orig).strip()}")
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
