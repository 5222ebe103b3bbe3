"""Peer reports: validated on load, matched to a dataset's objects by content hash, shown by stats and the card."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from factory.cli import cli
from factory.datasets.dataset import open_dataset
from factory.datasets.merge import merge_job
from factory.datasets.peer import PEER_REPORT_FORMAT, PeerReportError, compare_with_peer, load_peer_report
from factory.datasets.statistics import compute_stats


def _objects(dataset: Path) -> dict[str, str]:
    """object id → content hash, from the dataset's shard manifests."""
    with open_dataset(dataset) as ds:
        return {m.object_id: m.content_hash for _, m in ds.manifests() if m is not None}


def _report(path: Path, objects: dict[str, dict], threshold: float = 0.002) -> Path:
    fields = {"format": PEER_REPORT_FORMAT, "peer": "a peer", "settings": "s", "threshold": threshold}
    path.write_text(json.dumps({**fields, "objects": objects}))
    return path


def _entry(object_id: str, pairs: int, positives: int) -> dict:
    return {
        "object_id": object_id,
        "family": "f",
        "pairs": pairs,
        "collision_free": pairs,
        "positives": positives,
        "ours_pairs": pairs,
        "ours_positives": 0,
    }


def test_objects_are_matched_by_content_hash_not_by_id(tiny_dataset: Path, tmp_path: Path) -> None:
    hashes = _objects(tiny_dataset)
    first, second = sorted(hashes)[:2]
    report = _report(
        tmp_path / "peer.json",
        {
            hashes[first]: _entry(first, 40, 10),
            hashes[second]: _entry(second, 60, 30),
            # The same id as a dataset object but another mesh (another seed's catalog): not the same object.
            "0" * 64: _entry(first, 1000, 1000),
        },
    )
    with open_dataset(tiny_dataset) as ds:
        stats = compute_stats(ds)
        result = compare_with_peer(ds, stats, load_peer_report(report))
    assert result["matched_objects"] == 2
    assert result["peer_positive_fraction"] == pytest.approx((10 + 30) / (40 + 60))
    ours = [stats["objects"][o] for o in (first, second)]
    expected = sum(o["positives"] for o in ours) / sum(o["datapoints"] for o in ours)
    assert result["positive_fraction"] == pytest.approx(expected)


def test_a_bad_report_is_refused_naming_the_file_and_the_fault(tiny_dataset: Path, tmp_path: Path) -> None:
    bad = _report(tmp_path / "bad.json", {"a" * 64: _entry("x", 10, 11)})
    with pytest.raises(PeerReportError, match=r"bad\.json.*positives \(11\)"):
        load_peer_report(bad)
    result = CliRunner().invoke(cli, ["stats", str(tiny_dataset), "--peer", str(bad)])
    assert result.exit_code != 0 and "bad.json" in result.output
    by_id = _report(tmp_path / "by-id.json", {"bar_clamp": _entry("bar_clamp", 10, 3)})  # keyed by id, not hash
    with pytest.raises(PeerReportError, match=r"by-id\.json.*objects\.bar_clamp.*pattern"):
        load_peer_report(by_id)
    other_delta = _report(tmp_path / "delta.json", {}, threshold=0.004)
    result = CliRunner().invoke(cli, ["stats", str(tiny_dataset), "--peer", str(other_delta)])
    assert result.exit_code != 0 and "δ = 0.004" in result.output


def test_stats_and_the_card_show_the_peers_figure(tiny_job: Path, tiny_dataset: Path, tmp_path: Path) -> None:
    hashes = _objects(tiny_dataset)
    report = _report(tmp_path / "peer.json", {h: _entry(o, 50, 5) for o, h in hashes.items()})
    result = CliRunner().invoke(cli, ["stats", str(tiny_dataset), "--peer", str(report)])
    assert result.exit_code == 0, result.output
    assert "against 10.0% by a peer" in result.output
    as_json = json.loads(CliRunner().invoke(cli, ["stats", str(tiny_dataset), "--peer", str(report), "--json"]).stdout)
    assert as_json["peer"]["matched_objects"] == len(hashes)

    target = tmp_path / "ds"
    merge_job(str(tiny_job), target, progress=False, peer=load_peer_report(report))
    card = (target / "README.md").read_text()
    assert "**10.0%** by the peer" in card
    assert json.loads((target / "stats.json").read_text())["peer"]["peer_positive_fraction"] == pytest.approx(0.1)
