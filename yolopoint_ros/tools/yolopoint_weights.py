"""`yolopoint_weights`: list the official YOLOPoint weights, download one into the cache, describe a file, or
strip a training checkpoint down to what inference needs (how the bundled model is made)."""

from __future__ import annotations

import argparse

from yolopoint_ros.cli import report_error
from yolopoint_ros.errors import YolopointError
from yolopoint_ros.model import load_checkpoint, save_checkpoint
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
            save_checkpoint(args.out, model, meta.file_names, epoch=meta.epoch, **kept)
            print(f"yolopoint_weights: {args.out}: YOLOPoint-{meta.variant.upper()}, classes {list(meta.names)}")
        else:
            model, meta = load_checkpoint(args.path)
            params = sum(p.numel() for p in model.parameters())
            print(f"{meta.path}: YOLOPoint-{meta.variant.upper()}, {params:,} parameters, "
                  f"descriptor {model.descriptor_dim}, classes {list(meta.names)}, epoch {meta.epoch}")
    except (YolopointError, OSError) as exc:
        return report_error("yolopoint_weights", exc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
