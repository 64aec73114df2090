"""The dataset manifest (manifest.json): schema, layout hash, read/write with checks."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from dextacwam_ros.dataset.errors import LayoutMismatchError, ManifestError, SchemaVersionError
from dextacwam_ros.layout import Layout, LayoutError, layout_facts, layout_from_dict

SCHEMA_NAME = "dextacwam_ros.dataset"
SCHEMA_VERSION = 1
MANIFEST_NAME = "manifest.json"


def canonical_layout_json(layout: Layout) -> str:
    """The layout as canonical JSON (sorted keys, no spaces): comments and key order in the YAML do not matter."""
    return json.dumps(layout.raw, sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def layout_hash(layout: Layout) -> str:
    """sha256 (hex) of the layout facts a dataset depends on (`layout_facts`: blocks, joints, views, sizes,
    rate), as canonical JSON. Topic names are left out: renaming a stack topic does not invalidate data."""
    facts = json.dumps(layout_facts(layout), sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(facts.encode()).hexdigest()


def _whole_layout_hash(raw: dict[str, Any]) -> str:
    """The hash of the whole layout file (topics included), as manifests written before layout_facts hashing."""
    return hashlib.sha256(json.dumps(raw, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode()).hexdigest()


def _check_layout(path: Path, doc: dict[str, Any], layout: Layout) -> None:
    want = layout_hash(layout)
    raw = doc.get("layout")
    if not isinstance(raw, dict):
        if doc["layout_hash"] != want:
            raise LayoutMismatchError(
                f"{path}: built for layout {doc['layout_hash'][:16]}..., the layout in use is {want[:16]}... "
                "(params/layout.yaml changed since the build: rebuild the dataset)"
            )
        return
    try:
        built = layout_from_dict(raw)
    except (LayoutError, KeyError, TypeError, ValueError) as exc:
        raise LayoutMismatchError(f"{path}: the manifest's `layout` field is not a valid layout ({exc})") from None
    if doc["layout_hash"] not in (layout_hash(built), _whole_layout_hash(raw)):
        raise LayoutMismatchError(
            f"{path}: layout_hash {doc['layout_hash'][:16]}... does not match the manifest's own `layout` field "
            "(the manifest was edited or is corrupt: rebuild the dataset)"
        )
    have, now = layout_facts(built), layout_facts(layout)
    differ = sorted(k for k in now if have.get(k) != now[k])
    if differ:
        raise LayoutMismatchError(
            f"{path}: built for another layout: {', '.join(differ)} differ from the layout in use "
            "(params/layout.yaml changed since the build: rebuild the dataset, or load the layout it was built "
            "with; the manifest's `layout` field holds it)"
        )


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
        _check_layout(path, doc, layout)
    return doc
