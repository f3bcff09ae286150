"""The dataset card (README.md): Hub front matter that parses and whose globs match the shards, loading
snippets that run, licences from provenance, determinism, typed errors."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
import yaml

from pipelines import build_samples
from socnav_data.card import CARD_NAME, dataset_card, hub_licence, size_category, source_licences, write_card
from socnav_data.errors import NotASamplesDatasetError
from socnav_data.manifest import read_manifest
from socnav_data.schemas import arrow_schema


@pytest.fixture(scope="module")
def dataset(episodes_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("card") / "samples"
    build_samples.run(build_samples.PRESETS["small"], [episodes_dir], out, progress=False)
    return out


def _front_matter(text: str) -> dict:
    assert text.startswith("---\n")
    return yaml.safe_load(text.split("---\n", 2)[1])


def _code_blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", text, flags=re.S)


def test_front_matter_is_hub_metadata(dataset):
    m = read_manifest(dataset)
    meta = _front_matter(dataset_card(dataset, m))
    assert meta["license"] == "unknown"  # build-samples manifests record no licence yet
    assert meta["task_categories"] == ["robotics"]
    assert meta["size_categories"] == [size_category(m["counts"]["total"])] == ["n<1K"]
    assert set(m["counts"]["by_family"]) <= set(meta["tags"])
    names = [c["config_name"] for c in meta["configs"]]
    assert names == ["default", *sorted(m["counts"]["by_family"])]
    assert [c for c in meta["configs"] if c.get("default")] == meta["configs"][:1]


def test_data_files_globs_match_the_shards(dataset):
    """Every config's split glob matches exactly the manifest's shards of that (family,) split."""
    m = read_manifest(dataset)
    meta = _front_matter(dataset_card(dataset, m))
    shards = [f for f in m["files"] if f["path"].endswith(".parquet")]
    covered = set()
    for cfg in meta["configs"]:
        fam = None if cfg["config_name"] == "default" else cfg["config_name"]
        for entry in cfg["data_files"]:
            got = sorted(p.relative_to(dataset).as_posix() for p in dataset.glob(entry["path"]))
            want = sorted(f["path"] for f in shards if f["split"] == entry["split"] and fam in (None, f["family"]))
            assert got == want and got, (cfg["config_name"], entry)
            if fam is None:
                covered.update(got)
    assert covered == {f["path"] for f in shards}


def test_card_body(dataset):
    m = read_manifest(dataset)
    text = dataset_card(dataset, m)
    assert m["config_hash"] in text and m["kind"] in text and "episode.v1" in text
    assert f"**{m['counts']['total']:,} samples**" in text
    for name in arrow_schema(m["kind"]).names:
        assert f"| `{name}` |" in text
    assert "| `goal_path_m` | `double` | metres |" in text
    assert "from socnav_data.training.dataset import ShardDataset" in text
    assert "hive_partitioning = false" in text and "partitioning=None" in text
    assert 'load_dataset("parquet"' in text
    assert "not recorded in provenance" in text
    assert json.loads(_code_blocks(text, "json")[-1]) == m["config"]


def test_pyarrow_snippet_runs(dataset, monkeypatch):
    m = read_manifest(dataset)
    snippet = next(b for b in _code_blocks(dataset_card(dataset, m), "python") if "pyarrow.dataset" in b)
    monkeypatch.chdir(dataset.parent)
    (dataset / "report.html").write_text("<html></html>")  # a non-Parquet file in the folder is not read
    try:
        scope: dict = {}
        exec(snippet, scope)
    finally:
        (dataset / "report.html").unlink()
    assert scope["table"].num_rows == m["counts"]["by_split"]["train"]
    assert len(scope["jpegs"]) == 6 and scope["jpegs"][-1][:2] == b"\xff\xd8"


def test_loader_snippet_runs(dataset, monkeypatch):
    pytest.importorskip("torch")
    m = read_manifest(dataset)
    snippet = next(b for b in _code_blocks(dataset_card(dataset, m), "python") if "ShardDataset" in b)
    monkeypatch.chdir(dataset.parent)
    scope: dict = {}
    exec(snippet.replace("num_workers=2", "num_workers=0"), scope)  # the CI box has 2 cores shared
    assert scope["batch"]["obs"].shape[1:] == (6, 3, 160, 224)


def test_licences_from_provenance():
    base = {"counts": {"by_dataset": {"scand": 5, "sim_scene": 3}}, "inputs": []}
    assert source_licences(base) == {"scand": None, "sim_scene": None}
    assert hub_licence(source_licences(base)) == "unknown"
    same = {**base, "licenses": {"scand": "CC-BY-4.0", "sim_scene": "CC-BY-4.0"}}
    assert hub_licence(source_licences(same)) == "cc-by-4.0"
    mixed = {**base, "inputs": [{"id": "a", "sha256": "0" * 64, "dataset": "scand", "license": "CC-BY-4.0"},
                                {"id": "b", "sha256": "0" * 64, "dataset": "sim_scene", "license": "Apache-2.0"}]}
    assert source_licences(mixed) == {"scand": "CC-BY-4.0", "sim_scene": "Apache-2.0"}
    assert hub_licence(source_licences(mixed)) == "other"


def test_size_categories():
    assert [size_category(n) for n in (0, 999, 1000, 99_999, 100_000, 5_000_000)] == [
        "n<1K", "n<1K", "1K<n<10K", "10K<n<100K", "100K<n<1M", "1M<n<10M"]


def test_write_card_atomic_and_deterministic(dataset, tmp_path):
    ds = tmp_path / dataset.name
    shutil.copytree(dataset, ds)
    path = write_card(ds)
    assert path == ds / CARD_NAME
    first = path.read_bytes()
    assert write_card(ds, read_manifest(ds)).read_bytes() == first
    assert not list(ds.glob(".*.tmp"))
    assert first.decode() == dataset_card(dataset, read_manifest(dataset))  # same shards and name, same text


def test_write_card_refuses_other_folders(episodes_dir, tmp_path):
    with pytest.raises(NotASamplesDatasetError, match="build-samples"):
        write_card(episodes_dir)
    assert not (episodes_dir / CARD_NAME).exists()


def test_card_from_a_staging_folder(dataset, tmp_path):
    """A stage writes the card before its manifest, into `.{out}.partial`: the final name is passed."""
    staging = tmp_path / f".{dataset.name}.partial"
    shutil.copytree(dataset, staging)
    m = json.loads((staging / "_manifest.json").read_text())
    (staging / "_manifest.json").unlink()
    want = dataset_card(dataset, read_manifest(dataset))
    assert write_card(staging, m, name=dataset.name).read_text() == want
    assert write_card(staging, m).read_text() == want  # the staging name `.samples.partial` is recognised
    if (dataset / CARD_NAME).exists():  # the card build-samples wrote into its staging folder
        assert (dataset / CARD_NAME).read_text() == want


def test_licences_travel_from_the_episodes_to_the_manifest_and_card(episodes_dir, tmp_path):
    """An Episode's source.license (set by convert-logs/reconstruct `--set license=...`) reaches the
    samples' manifest (per input and by dataset) and the card's front matter."""
    eps = tmp_path / "eps"
    shutil.copytree(episodes_dir, eps)
    for d in sorted(eps.iterdir()):
        rec = json.loads((d / "episode.json").read_text())
        rec["source"]["license"] = "CC-BY-4.0"
        (d / "episode.json").write_text(json.dumps(rec))
    out = tmp_path / "samples"
    build_samples.run(build_samples.PRESETS["small"], [eps], out, progress=False)
    m = read_manifest(out)
    assert set(m["licenses"].values()) == {"CC-BY-4.0"}
    assert all(inp["license"] == "CC-BY-4.0" and inp["dataset"] for inp in m["inputs"])
    assert _front_matter((out / CARD_NAME).read_text())["license"] == "cc-by-4.0"


def test_convert_logs_records_the_licence_it_is_given(tmp_path):
    from cli.main import main
    from socnav_data.logs.synthetic_logs import BagSpec, write_bag

    bag = write_bag(tmp_path / "spot.bag", BagSpec())
    out = tmp_path / "eps"
    assert main(["convert-logs", str(bag), "--preset", "scand_spot", "--set", "license=CC-BY-4.0", "--out", str(out), "-q"]) == 0
    recs = [json.loads(p.read_text()) for p in sorted(out.glob("*/episode.json"))]
    assert recs and all(r["source"]["license"] == "CC-BY-4.0" for r in recs)
