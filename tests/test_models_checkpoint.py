"""Model files: save/load round trip and the bad-file errors (symbol_predictor.checkpoint)."""
import pytest
import torch

from symbol_predictor.checkpoint import load_checkpoint, save_checkpoint
from symbol_predictor.models import EmbeddingConfig, EmbeddingNet, build


def _seq(**kw):
    torch.manual_seed(0)
    return build("seq2seq", n_symbols=6, hidden=16, window=5, **kw).eval()


def test_round_trip_keeps_weights_config_and_meta(tmp_path):
    m = _seq(n_tasks=4)
    path = save_checkpoint(tmp_path / "m.pt", m, {"task": "ABCDEF", "metrics": {"x": 0.5}})
    got, meta = load_checkpoint(path, "seq2seq")
    assert got.cfg == m.cfg and not got.training
    assert meta["task"] == "ABCDEF" and meta["metrics"] == {"x": 0.5} and "commit" in meta
    x, s, t = torch.randn(2, 5, 16), torch.randint(0, 7, (2, 5)), torch.tensor([1, 2])
    with torch.no_grad():
        assert torch.equal(m(x, s, t), got(x, s, t))
    cnn = EmbeddingNet(EmbeddingConfig(n_classes=6, input_size=16, channels=(4, 8))).eval()
    got, _ = load_checkpoint(save_checkpoint(tmp_path / "e.pt", cnn), "embedding")
    assert got.cfg.channels == (4, 8)
    x = torch.randint(0, 256, (3, 16, 16, 3), dtype=torch.uint8)
    with torch.no_grad():
        assert torch.equal(cnn(x), got(x))
    assert not list(tmp_path.glob(".*"))           # no temp files left behind


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nothing\.pt not found.*expected a sil-symbol"):
        load_checkpoint(tmp_path / "nothing.pt")


def test_corrupt_files(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00\x01 definitely not a model" * 10)
    with pytest.raises(ValueError, match=r"junk\.pt is corrupt"):
        load_checkpoint(junk)
    good = save_checkpoint(tmp_path / "good.pt", _seq())
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[:2000])
    with pytest.raises(ValueError, match=r"cut\.pt is corrupt"):
        load_checkpoint(cut)
    plain = tmp_path / "plain.pt"
    torch.save({"weights": torch.zeros(3)}, plain)
    with pytest.raises(ValueError, match=r"plain\.pt is not a symbol-predictor checkpoint"):
        load_checkpoint(plain)


def test_mismatched_files(tmp_path):
    path = save_checkpoint(tmp_path / "s.pt", _seq())
    with pytest.raises(ValueError, match=r"holds a 'seq2seq' model; expected embedding"):
        load_checkpoint(path, "embedding")
    blob = torch.load(path, weights_only=True)
    blob["config"]["hidden"] = 32                     # weights no longer fit the config
    torch.save(blob, tmp_path / "wrong.pt")
    with pytest.raises(ValueError, match=r"wrong\.pt: weights or config do not match"):
        load_checkpoint(tmp_path / "wrong.pt")
    blob["config"] = {"bogus_field": 1}
    torch.save(blob, tmp_path / "cfg.pt")
    with pytest.raises(ValueError, match=r"cfg\.pt: weights or config do not match"):
        load_checkpoint(tmp_path / "cfg.pt")
    blob = torch.load(path, weights_only=True)
    blob["version"] = 99
    torch.save(blob, tmp_path / "v99.pt")
    with pytest.raises(ValueError, match=r"v99\.pt has checkpoint version 99"):
        load_checkpoint(tmp_path / "v99.pt")
