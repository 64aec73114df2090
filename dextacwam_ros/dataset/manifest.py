"""The dataset manifest (manifest.json): schema, layout hash, read/write with checks."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from dextacwam_ros.dataset.errors import LayoutMismatchError, ManifestError, SchemaVersionError
from dextacwam_ros.layout import Layout

SCHEMA_NAME = "dextacwam_ros.dataset"
SCHEMA_VERSION = 1
MANIFEST_NAME = "manifest.json"


def canonical_layout_json(layout: Layout) -> str:
    """The layout as canonical JSON (sorted keys, no spaces): comments and key order in the YAML do not matter."""
    return json.dumps(layout.raw, sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def layout_hash(layout: Layout) -> str:
    """sha256 (hex) of the canonical layout JSON."""
    return hashlib.sha256(canonical_layout_json(layout).encode()).hexdigest()


def write_json_atomic(path: Path, doc: dict[str, Any]) -> None:
    """Write JSON to path.tmp, fsync, rename over path (readers never see a half-written manifest)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1, allow_nan=False)
        fh.write("\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_manifest(root: str | Path, layout: Layout | None = None, check_layout: bool = True) -> dict[str, Any]:
    """Load and check manifest.json: schema name and version, and the layout hash against `layout` (when given)."""
    path = Path(root) / MANIFEST_NAME
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ManifestError(f"{path}: no manifest (not a dataset directory, or the build did not finish)") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ManifestError(f"{path}: manifest is not valid JSON ({exc})") from exc
    if not isinstance(doc, dict):
        raise ManifestError(f"{path}: manifest is not a JSON object")
    if doc.get("schema") != SCHEMA_NAME or doc.get("schema_version") != SCHEMA_VERSION:
        raise SchemaVersionError(
            f"{path}: schema {doc.get('schema')!r} version {doc.get('schema_version')!r}; this code reads "
            f"{SCHEMA_NAME!r} version {SCHEMA_VERSION} (rebuild the dataset with dextacwam-dataset)"
        )
    for key in ("layout_hash", "episodes", "split", "stats", "window", "arrays", "params"):
        if key not in doc:
            raise ManifestError(f"{path}: manifest has no {key!r}")
    if layout is not None and check_layout:
        want = layout_hash(layout)
        if doc["layout_hash"] != want:
            raise LayoutMismatchError(
                f"{path}: built for layout {doc['layout_hash'][:16]}..., the layout in use is {want[:16]}... "
                "(params/layout.yaml changed since the build: rebuild the dataset, or load the layout it was built "
                "with; the manifest's `layout` field holds it)"
            )
    return doc
