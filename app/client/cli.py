"""``tremor upload BUNDLE --url URL --key KEY``: send one session bundle to the service.

Prints the session id on stdout (the progress bar goes to stderr). Exit codes: 0 the
session is stored (also when it was already: duplicate), 2 the service refused the
bundle (every problem is printed on stderr), 1 the upload could not be completed
(run the same command again to resume it).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("upload", help="upload a session bundle (resumable)",
                              description=__doc__)
    p.add_argument("bundle", type=Path, help="bundle directory or .zip/.tar/.tar.gz archive")
    p.add_argument("--url", required=True, help="service base URL, e.g. http://server:8000")
    p.add_argument("--key", default=os.environ.get("TREMOR_STATION_KEY"),
                   required="TREMOR_STATION_KEY" not in os.environ,
                   help="station API key (default: $TREMOR_STATION_KEY)")
    p.add_argument("--chunk-mb", type=float, default=32.0,
                   help="MiB per request (default 32); smaller resumes with less re-sent data")
    p.add_argument("--format", choices=("zip", "tar", "tar.gz"), default="tar",
                   help="archive format when BUNDLE is a directory (default tar: the "
                        "service writes its large files to disk once)")
    p.add_argument("--retries", type=int, default=8, help="attempts per failing step (default 8)")
    p.add_argument("--state-file", type=Path, default=None,
                   help="where unfinished uploads are remembered "
                        "(default ~/.local/state/tremor/uploads.json)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the outcome as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from app.client.upload import BundleRefused, UploadError, upload_bundle

    if args.chunk_mb <= 0:
        print(f"--chunk-mb must be > 0, got {args.chunk_mb}", file=sys.stderr)
        return 1
    try:
        result = upload_bundle(args.bundle, args.url, args.key,
                               chunk_bytes=int(args.chunk_mb * (1 << 20)),
                               state_file=args.state_file, retries=args.retries,
                               progress=not args.no_progress, fmt=args.format)
    except BundleRefused as exc:
        print(f"refused: {exc}", file=sys.stderr)
        return 2
    except (UploadError, ValueError, OSError) as exc:
        print(f"upload failed: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"session_id": result.session_id, "status": result.status,
                          "duplicate": result.duplicate, "sha256": result.sha256}))
    else:
        print(result.session_id)
        if result.duplicate:
            print("(already uploaded: existing session)", file=sys.stderr)
    return 0
