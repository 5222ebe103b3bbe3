"""Peer reports: another implementation's labels on the same objects, set beside a dataset's own.

A peer report (``bench/peer/`` writes one from a local run of Dex-Net's code) holds, per object, the positive and
collision-free fractions over the object's aligned (grasp, stable pose) pairs that the peer's labelling gave.
Objects are matched to a dataset's by the content hash of the prepared mesh, never by id: ids are positions in a
catalog, so the same id names different objects under another seed or source.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, StringConstraints, ValidationError, model_validator

from factory.core.errors import BadInput
from factory.core.formats import Record
from factory.datasets.dataset import Dataset

PEER_REPORT_FORMAT = "factory-peer-report/1"
# A prepared mesh's content hash, as object manifests record it: a key that is not one never matches an object.
ContentHash = Annotated[str, StringConstraints(pattern=r"^[0-9a-f]{64}$")]


class PeerReportError(BadInput, ValueError):
    """A peer report that cannot be used; the message names the file and the fault."""


class PeerObject(Record):
    """One object's labels by the peer and by the factory, on the same prepared mesh and stable poses."""

    object_id: str = Field(description="The object's id in the run that made the report.")
    family: str = Field(description="Procedural family, or 'real-…' for a mesh from a file.")
    pairs: int = Field(ge=0, description="Aligned (grasp, stable pose) pairs the peer labelled.")
    collision_free: int = Field(ge=0, description="Of those, collision-free.")
    positives: int = Field(ge=0, description="Of those, collision-free with robust ε above δ.")
    ours_pairs: int = Field(ge=0, description="The factory's aligned pairs in the same run.")
    ours_positives: int = Field(ge=0, description="The factory's positives in the same run.")

    @model_validator(mode="after")
    def _counts(self) -> PeerObject:
        if not self.positives <= self.collision_free <= self.pairs:
            raise ValueError(
                f"{self.object_id}: positives ({self.positives}) ≤ collision-free ({self.collision_free}) ≤ pairs "
                f"({self.pairs}) does not hold"
            )
        if self.ours_positives > self.ours_pairs:
            raise ValueError(
                f"{self.object_id}: ours_positives ({self.ours_positives}) > ours_pairs ({self.ours_pairs})"
            )
        return self

    @property
    def positive_fraction(self) -> float | None:
        return self.positives / self.pairs if self.pairs else None


class PeerReport(Record):
    """peer-report.json: what ran, with which settings, and each object's counts keyed by content hash."""

    format: Literal["factory-peer-report/1"]
    peer: str = Field(description="The peer's code and commits, e.g. 'Dex-Net dff3940, meshpy 4e0fc8c, …'.")
    settings: str = Field(description="The parameters both sides ran with.")
    threshold: float = Field(gt=0, allow_inf_nan=False, description="δ of both sides' labels.")
    objects: dict[ContentHash, PeerObject] = Field(description="Content hash of the prepared mesh → counts.")


def load_peer_report(path: str | Path) -> PeerReport:
    """Read and validate a peer report; raises :class:`PeerReportError` naming the file and the fault."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise PeerReportError(f"peer report {path}: cannot be read ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise PeerReportError(f"peer report {path}: not JSON ({exc})") from None
    try:
        return PeerReport.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "(top level)"
        raise PeerReportError(f"peer report {path}: {where}: {first['msg']}") from None


def compare_with_peer(ds: Dataset, stats: dict[str, Any], report: PeerReport) -> dict[str, Any]:
    """The dataset's positive fraction beside the peer's, over the objects both labelled.

    Objects are matched by the content hash their shard manifests record. The dataset's figure is over its
    datapoints of the matched objects; the peer's over its aligned pairs (a datapoint is one of those pairs in
    one image, so with the same images per pose the two weightings agree). Refused (PeerReportError) when δ
    differs, since the fractions would then count different labels.
    """
    if abs(report.threshold - stats["threshold"]) > 1e-12:
        raise PeerReportError(
            f"the peer report labels at δ = {report.threshold:g}, the statistics at δ = {stats['threshold']:g}; "
            "give --threshold to match it"
        )
    hashes = {m.object_id: m.content_hash for _, m in ds.manifests() if m is not None}
    rows = []
    for object_id, o in stats["objects"].items():
        peer = report.objects.get(hashes.get(object_id, ""))
        if peer is None or not peer.pairs or not o["datapoints"]:
            continue
        rows.append(
            {
                "object_id": object_id,
                "family": o["family"],
                "positive_fraction": o["positive_fraction"],
                "peer_positive_fraction": peer.positive_fraction,
                "datapoints": o["datapoints"],
                "peer_pairs": peer.pairs,
            }
        )
    ours = sum(r["positive_fraction"] * r["datapoints"] for r in rows)
    ours_n = sum(r["datapoints"] for r in rows)
    theirs = sum(r["peer_positive_fraction"] * r["peer_pairs"] for r in rows)
    theirs_n = sum(r["peer_pairs"] for r in rows)
    return {
        "peer": report.peer,
        "settings": report.settings,
        "matched_objects": len(rows),
        "dataset_objects": len(stats["objects"]),
        "report_objects": len(report.objects),
        "positive_fraction": ours / ours_n if ours_n else None,
        "peer_positive_fraction": theirs / theirs_n if theirs_n else None,
        "objects": rows,
    }


def format_peer(comparison: dict[str, Any]) -> list[str]:
    """Lines for ``factory stats`` and the card: the two fractions over the matched objects."""

    def pct(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.1%}"

    return [
        f"peer         {pct(comparison['positive_fraction'])} here against {pct(comparison['peer_positive_fraction'])} "
        f"by {comparison['peer']} on the {comparison['matched_objects']} of {comparison['dataset_objects']} objects "
        f"both labelled (report: {comparison['report_objects']} objects)"
    ]
