"""Pins the OpenAPI schema of KubeRay's CRDs for tests/test_deploy.py.

Usage: ``python deploy/kuberay/schemas/pin_crds.py ray.io_rayclusters.yaml ray.io_rayjobs.yaml`` with KubeRay's
CRD files (``ray-operator/config/crd/bases/`` of a release tag). For each it writes
``<plural>.<version>.schema.json.gz`` beside this script: the ``openAPIV3Schema`` of the CRD's stored version, without
its ``description`` texts (a CRD file is about 1 MB, almost all of it descriptions; they take no part in validation).
The output is deterministic (sorted keys, gzip without a timestamp), so re-pinning the same files changes nothing.
Record the tag and the files' blob ids and sha256 in README.md.
"""

from __future__ import annotations

import gzip
import json
import sys
from pathlib import Path
from typing import Any

import yaml

HERE = Path(__file__).resolve().parent
# Keywords whose value is one schema, a list of schemas, or a map of names to schemas (the structural-schema subset
# that Kubernetes allows in a CRD).
_ONE = ("items", "additionalProperties", "not")
_LIST = ("anyOf", "allOf", "oneOf")
_MAP = ("properties", "patternProperties")


def strip_descriptions(schema: Any) -> Any:
    """The schema without ``description`` keywords, walking only the positions that hold schemas (so a property that is
    itself named ``description`` survives)."""
    if not isinstance(schema, dict):
        return schema  # `additionalProperties: false`
    out = {k: v for k, v in schema.items() if k != "description"}
    for key in _ONE:
        if key in out:
            out[key] = strip_descriptions(out[key])
    for key in _LIST:
        if key in out:
            out[key] = [strip_descriptions(s) for s in out[key]]
    for key in _MAP:
        if key in out:
            out[key] = {name: strip_descriptions(s) for name, s in out[key].items()}
    return out


def pin(crd_file: Path) -> Path:
    """Writes the stored version's schema of the CRD in ``crd_file``; returns the path written."""
    crd = yaml.safe_load(crd_file.read_text())
    if crd.get("kind") != "CustomResourceDefinition":
        raise ValueError(f"{crd_file}: not a CustomResourceDefinition (kind {crd.get('kind')!r})")
    stored = [v for v in crd["spec"]["versions"] if v.get("storage")]
    if len(stored) != 1:
        raise ValueError(f"{crd_file}: expected one stored version, found {len(stored)}")
    version = stored[0]
    schema = strip_descriptions(version["schema"]["openAPIV3Schema"])
    out = HERE / f"{crd['spec']['names']['plural']}.{version['name']}.schema.json.gz"
    data = json.dumps(schema, sort_keys=True, separators=(",", ":")).encode()
    tmp = out.with_name(out.name + ".tmp")
    with open(tmp, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) as gz:
        gz.write(data)
    tmp.replace(out)
    return out


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for arg in sys.argv[1:]:
        print(pin(Path(arg)))
