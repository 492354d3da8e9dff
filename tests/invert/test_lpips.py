"""LPIPS from user-supplied safetensors (random weights here, in the published key layout)."""

import pytest
import torch
from safetensors.torch import save_file

from panohair.cli import main
from panohair.errors import InputError
from panohair.invert.lpips import LPIPS, load_lpips
from panohair.invert.pti import image_loss


def _weights(path, drop=None, bad_shape=None):
    torch.manual_seed(0)
    ref = LPIPS()
    tensors = {}
    for i, conv in ref.features.items():
        tensors[f"features.{i}.weight"] = torch.randn_like(conv.weight) * 0.05
        tensors[f"features.{i}.bias"] = torch.randn_like(conv.bias) * 0.01
    for k, w in enumerate(ref.lins):
        tensors[f"lin{k}.model.1.weight"] = torch.rand_like(w)
    if drop:
        tensors.pop(drop)
    if bad_shape:
        tensors[bad_shape] = torch.zeros(2, 2)
    save_file(tensors, str(path))
    return path, tensors


def test_lpips_is_zero_for_equal_images_positive_otherwise_and_loads_every_weight(tmp_path):
    path, tensors = _weights(tmp_path / "lpips.safetensors")
    model = load_lpips(path)
    assert torch.equal(model.features["3"].weight, tensors["features.3.weight"])
    assert torch.equal(model.lins[4], tensors["lin4.model.1.weight"])
    g = torch.Generator().manual_seed(1)
    x, y = torch.rand(2, 3, 64, 64, generator=g), torch.rand(2, 3, 64, 64, generator=g)
    assert float(model(x, x)) == 0.0
    d = model(x, y)
    assert float(d) > 0 and abs(float(d) - float(model(y, x))) < 1e-6
    # Closer images are closer: a slightly blurred x is nearer to x than an unrelated y.
    blurred = torch.nn.functional.avg_pool2d(x, 3, 1, 1, count_include_pad=False)
    assert float(model(x, blurred)) < float(d)
    # In the inversion loss it adds exactly lpips_weight × the distance.
    base = image_loss(y[:1], x[:1], 0.5)[0]
    with_lpips = image_loss(y[:1], x[:1], 0.5, lpips=model, lpips_weight=2.0)[0]
    torch.testing.assert_close(with_lpips - base, 2.0 * model(y[:1], x[:1]))


@pytest.mark.parametrize("kw, fragment", [
    ({"drop": "lin2.model.1.weight"}, "lack lin2.model.1.weight"),
    ({"bad_shape": "features.0.weight"}, "features.0.weight is (2, 2)"),
])
def test_bad_lpips_files_are_refused(tmp_path, kw, fragment):
    path, _ = _weights(tmp_path / "w.safetensors", **kw)
    with pytest.raises(InputError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        load_lpips(path)


def test_invert_refuses_an_unreadable_lpips_file_before_any_work(tmp_path, capsys):
    from PIL import Image

    Image.new("RGB", (128, 128), (200, 120, 90)).save(tmp_path / "p.png")
    (tmp_path / "w.safetensors").write_bytes(b"\x00" * 50)
    code = main(["invert", "--image", str(tmp_path / "p.png"), "--lpips", str(tmp_path / "w.safetensors"),
                 "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "not a readable safetensors file" in err[0]
    assert not (tmp_path / "o").exists()
