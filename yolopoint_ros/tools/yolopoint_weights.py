"""`yolopoint_weights`: list the official YOLOPoint weights, download one into the cache, describe a file, or
strip a training checkpoint down to what inference needs, with the inference settings it carries (how the
bundled model is made)."""

from __future__ import annotations

import argparse

from yolopoint_ros.cli import report_error
from yolopoint_ros.errors import ConfigError, YolopointError
from yolopoint_ros.features.yolopoint_config import WEIGHT_SETTINGS, parse_settings, settings_summary, weights_config
from yolopoint_ros.model import CheckpointInfo, load_checkpoint, save_checkpoint
from yolopoint_ros.model.weights import OFFICIAL_WEIGHTS, default_cache_dir, fetch_weights


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="yolopoint_weights", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="official weights and their URLs")
    fetch = sub.add_parser("fetch", help="download NAME into the cache (verified, atomic) and print its path")
    fetch.add_argument("name", help="e.g. YOLOPointS_kitti, or any name together with --url")
    fetch.add_argument("--url", help="download from this URL instead of the official one")
    fetch.add_argument("--cache-dir", help=f"default: $YOLOPOINT_WEIGHTS_DIR or {default_cache_dir()}")
    fetch.add_argument("--sha256", help="expected checksum of the file")
    info = sub.add_parser("info", help="variant, classes and epoch of a checkpoint file")
    info.add_argument("path")
    strip = sub.add_parser("strip", help="copy a checkpoint without its optimizer state (about a third the size)")
    strip.add_argument("checkpoint", help="a yolopoint_train checkpoint, e.g. RUN/best.pth.tar")
    strip.add_argument("out", help="the file to write (official layout, loadable like any YOLOPoint checkpoint)")
    strip.add_argument("--yolopoint", action="append", metavar="NAME=VALUE",
                       help=f"write this inference setting into the file (one of {', '.join(WEIGHT_SETTINGS)}; "
                            "repeatable); the others stay as the checkpoint has them")
    args = parser.parse_args(argv)
    try:
        if args.command == "list":
            for name, url in OFFICIAL_WEIGHTS.items():
                print(f"{name:18s} {url}")
        elif args.command == "fetch":
            print(fetch_weights(args.name, url=args.url, cache_dir=args.cache_dir, sha256=args.sha256))
        elif args.command == "strip":
            model, meta = load_checkpoint(args.checkpoint)
            kept = {k: meta.extra[k] for k in ("global_step", "fitness") if k in meta.extra}
            inference = _inference_entry(meta, parse_settings(args.yolopoint))
            save_checkpoint(args.out, model, meta.file_names, inference=inference, epoch=meta.epoch, **kept)
            print(f"yolopoint_weights: {args.out}: YOLOPoint-{meta.variant.upper()}, classes {list(meta.names)}, "
                  f"{_settings_text(inference, args.out)}")
        else:
            model, meta = load_checkpoint(args.path)
            params = sum(p.numel() for p in model.parameters())
            print(f"{meta.path}: YOLOPoint-{meta.variant.upper()}, {params:,} parameters, "
                  f"descriptor {model.descriptor_dim}, classes {list(meta.names)}, epoch {meta.epoch}, "
                  f"{_settings_text(meta.inference, meta.path)}")
    except (YolopointError, OSError) as exc:
        return report_error("yolopoint_weights", exc)
    return 0


def _inference_entry(meta: CheckpointInfo, settings: dict[str, object]) -> dict[str, object] | None:
    """The `inference` entry of a stripped copy: the checkpoint's (none stays none, official values) with
    `settings` written over it, completed to every WEIGHT_SETTINGS setting."""
    other = sorted(set(settings) - set(WEIGHT_SETTINGS))
    if other:
        raise ConfigError(f"--yolopoint {', '.join(other)}: a checkpoint carries only {', '.join(WEIGHT_SETTINGS)}; "
                          "set the others where the network runs (vo_node parameters, vo_offline --yolopoint)")
    if not settings:
        return meta.inference
    config, _ = weights_config(meta.inference, settings, str(meta.path))
    return {name: getattr(config, name) for name in WEIGHT_SETTINGS}


def _settings_text(inference: dict[str, object] | None, path: object) -> str:
    return f"inference settings {settings_summary(*weights_config(inference, checkpoint=str(path)))}"


if __name__ == "__main__":
    raise SystemExit(main())
