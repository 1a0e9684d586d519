"""FixedCentroids: a user-given skill layout in place of a VQ-VAE fit (recipes/edl.py --centroids)."""
import json
from pathlib import Path

import pytest
import torch

from edl_torchrl.envs import get_maze
from edl_torchrl.stages import FixedCentroids
from edl_torchrl.stages.discovery import RANDOM_CODE_STD

ANCHOR = Path(__file__).resolve().parents[1] / "docs" / "anchors" / "original_bottleneck_run1_centroids.json"


def test_anchor_file_loads_with_seeded_random_codes():
    maze = get_maze("bottleneck")
    a = FixedCentroids.from_json(ANCHOR, maze=maze)
    b = FixedCentroids.from_json(ANCHOR, maze=maze)
    c = FixedCentroids.from_json(ANCHOR, codebook_seed=1)
    assert a.num_codes == 10 and a.code_size == 16 and a.used_codes == list(range(10)) and a.dead_codes == []
    assert a.centroids()[5].tolist() == pytest.approx([1.13, 7.97])
    assert torch.equal(a.codebook(), b.codebook()) and not torch.equal(a.codebook(), c.codebook())
    assert 0.5 * RANDOM_CODE_STD < a.codebook().std().item() < 1.5 * RANDOM_CODE_STD
    prior = a.skill_prior(seed=0)
    assert prior.num_skills == 10 and torch.equal(prior.embedding, a.codebook())
    summary = a.summary()
    assert summary["codebook_seed"] == 0 and "random" in summary["codebook"] and len(summary["centroids"]) == 10


def test_codebook_from_file(tmp_path):
    path = tmp_path / "layout.json"
    path.write_text(json.dumps({"centroids": [[0, 0], [1, 1], [2, 2]], "codebook": [[1, 0], [0, 1], [1, 1]]}))
    layout = FixedCentroids.from_json(path)
    assert layout.code_size == 2 and layout.codebook()[2].tolist() == [1.0, 1.0] and layout.codebook_seed is None


@pytest.mark.parametrize("content, message", [
    (None, "no centroids file"),
    ("{not json", "not valid JSON"),
    ('{"goals": []}', "must hold a JSON object"),
    ('{"centroids": [[1, 2, 3], [4, 5, 6]]}', r"shape \[K >= 2, 2\]"),
    ('{"centroids": [[1, 2]]}', r"shape \[K >= 2, 2\]"),
    ('{"centroids": [[1, 2], [1, "a"]]}', "number lists"),
    ('{"centroids": [[1, 1], [12, 1]]}', r"centroids \[1\] lie outside"),
    ('{"centroids": [[1, 1], [2, 2]], "codebook": [[1, 0]]}', "one row per centroid"),
])
def test_bad_files_are_refused_with_the_file_named(tmp_path, content, message):
    path = tmp_path / "bad.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises((ValueError, FileNotFoundError), match=message) as err:
        FixedCentroids.from_json(path, maze=get_maze("bottleneck"))
    assert "bad.json" in str(err.value)


def test_an_encoder_codebook_gives_nearby_goals_nearby_codes(tmp_path):
    """recipes/encoder_codebook.py: each goal's vector is a fitted VQ-VAE's encoder output there."""
    import subprocess
    import sys

    from edl_torchrl.stages import DiscoverConfig, discover, explore_oracle

    maze = get_maze("bottleneck")
    states = explore_oracle(maze, 512, generator=torch.Generator().manual_seed(0))
    run = tmp_path / "run"
    artifact = discover(states, DiscoverConfig(num_iterations=400), run_dir=run / "discover", seed=0, progress=False)
    goals = torch.tensor([[1.0, 1.0], [1.2, 1.1], [8.5, 8.5]])
    codes = artifact.encode_goals(goals)
    assert codes.shape == (3, artifact.code_size)
    assert (codes[0] - codes[1]).norm() < (codes[0] - codes[2]).norm()
    out = tmp_path / "with_codebook.json"
    done = subprocess.run([sys.executable, str(ANCHOR.parents[2] / "recipes" / "encoder_codebook.py"), "--vqvae-run",
                           str(run), "--centroids", str(ANCHOR), "--out", str(out)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-1500:]
    layout = FixedCentroids.from_json(out, maze=maze)
    assert layout.codebook_seed is None and layout.code_size == artifact.code_size
    anchor_goals = FixedCentroids.from_json(ANCHOR).goals
    assert torch.allclose(layout.codebook(), artifact.encode_goals(anchor_goals), atol=1e-5)
    from edl_torchrl.pipelines.inputs import content_hash  # the VQ-VAE it came from, by content

    assert json.loads(out.read_text())["vqvae_sha256"] == content_hash([run / "discover" / "vqvae.pt"], run / "discover")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    done = subprocess.run([sys.executable, str(ANCHOR.parents[2] / "recipes" / "encoder_codebook.py"), "--vqvae-run",
                           str(run), "--centroids", str(bad), "--out", str(out)], capture_output=True, text=True)
    assert done.returncode == 2 and "bad.json is not valid JSON" in done.stderr and "Traceback" not in done.stderr
    missing = subprocess.run([sys.executable, str(ANCHOR.parents[2] / "recipes" / "encoder_codebook.py"), "--vqvae-run",
                              str(tmp_path), "--centroids", str(ANCHOR), "--out", str(out)], capture_output=True, text=True)
    assert missing.returncode == 2 and "no discover/ stage" in missing.stderr


def test_encoder_codebook_refuses_a_vqvae_of_another_maze(tmp_path):
    """The centroids file names the bottleneck maze; a VQ-VAE run of the square maze is refused in one line."""
    import json
    import subprocess
    import sys

    run = tmp_path / "square_run"
    (run / "discover").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"run": {"recipe": "edl", "EDLOptions": {"maze": "square"}}}))
    done = subprocess.run([sys.executable, str(ANCHOR.parents[2] / "recipes" / "encoder_codebook.py"), "--vqvae-run",
                           str(run), "--centroids", str(ANCHOR), "--out", str(tmp_path / "x.json")],
                          capture_output=True, text=True)
    assert done.returncode == 2 and "is for maze 'bottleneck'" in done.stderr, done.stderr[-800:]
    assert not (tmp_path / "x.json").exists()
