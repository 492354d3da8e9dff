import json
import math

import numpy as np
import pytest
import torch
from PIL import Image

from panohair.errors import InputError
from panohair.geometry.cameras import camera_vector, frontal_camera, yaw_pitch_pose
from panohair.invert.inputs import camera_yaw_degrees, load_camera, load_photo

COLOUR = (200, 60, 30)


def _solid(size, colour=COLOUR, mode="RGB"):
    return Image.new(mode, size, colour)


@pytest.mark.parametrize("fmt,ext", [("PNG", "png"), ("JPEG", "jpg"), ("WEBP", "webp"),
                                     ("BMP", "bmp"), ("TIFF", "tif")])
def test_formats_round_trip(tmp_path, fmt, ext):
    p = tmp_path / f"photo.{ext}"
    _solid((96, 96)).save(p, format=fmt)
    image, info = load_photo(p, 64)
    assert image.shape == (1, 3, 64, 64) and image.dtype == torch.float32
    # Lossy formats move a flat colour by a few levels at most.
    expected = torch.tensor(COLOUR, dtype=torch.float32).view(1, 3, 1, 1) / 255
    assert (image - expected).abs().max() < 6 / 255
    assert info == {"source_size": [96, 96], "crop": [0, 0, 96, 96], "resolution": 64, "mode": "RGB"}


def test_rgba_composites_over_grey(tmp_path):
    arr = np.zeros((64, 64, 4), np.uint8)
    arr[:, :32] = (*COLOUR, 255)  # left half opaque colour, right half fully transparent red
    arr[:, 32:] = (255, 0, 0, 0)
    p = tmp_path / "alpha.png"
    Image.fromarray(arr, "RGBA").save(p)
    image, info = load_photo(p, 64)
    assert info["mode"] == "RGBA"
    torch.testing.assert_close(image[0, :, :, 40:], torch.full((3, 64, 24), 0.82), atol=1e-6, rtol=0)
    left = torch.tensor(COLOUR, dtype=torch.float32).view(3, 1, 1) / 255
    torch.testing.assert_close(image[0, :, :, :24], left.expand(3, 64, 24), atol=1e-6, rtol=0)
    image, _ = load_photo(p, 64, background=0.0)
    assert image[0, :, :, 40:].abs().max() < 1e-6


def _palette_image(indices: np.ndarray, colours: list[tuple[int, int, int]]) -> Image.Image:
    im = Image.fromarray(indices.astype(np.uint8), "P")
    im.putpalette([v for c in colours for v in c])
    return im


def test_palette_colour_image(tmp_path):
    p = tmp_path / "pal.png"
    _palette_image(np.zeros((80, 80)), [COLOUR, (0, 255, 0)]).save(p)
    image, info = load_photo(p, 32)
    assert info["mode"] == "P"
    expected = torch.tensor(COLOUR, dtype=torch.float32).view(1, 3, 1, 1) / 255
    assert (image - expected).abs().max() < 1e-5


def test_cmyk_is_converted(tmp_path):
    p = tmp_path / "cmyk.jpg"
    _solid((64, 64)).convert("CMYK").save(p)
    image, info = load_photo(p, 32)
    assert info["mode"] == "CMYK" and image.shape == (1, 3, 32, 32)
    assert image[0, 0].mean() > image[0, 2].mean() + 0.3  # still red-dominant


def test_centre_crop_of_wide_image(tmp_path):
    arr = np.zeros((100, 200, 3), np.uint8)
    arr[:] = (255, 0, 0)
    arr[:, 50:150] = (0, 0, 255)
    p = tmp_path / "wide.png"
    Image.fromarray(arr).save(p)
    image, info = load_photo(p, 64)
    assert info["source_size"] == [200, 100] and info["crop"] == [50, 0, 150, 100]
    assert image[0, 2].min() > 0.95 and image[0, 0].max() < 0.05


def test_tall_image_crop(tmp_path):
    p = tmp_path / "tall.png"
    _solid((70, 131)).save(p)
    _, info = load_photo(p, 32)
    assert info["crop"] == [0, 30, 70, 100]


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_photo(tmp_path / "nope.png", 64)


def test_text_file_is_not_an_image(tmp_path):
    p = tmp_path / "x.png"
    p.write_text("hello, not a picture\n")
    with pytest.raises(InputError, match=r"x\.png is not an image"):
        load_photo(p, 64)


def test_truncated_png(tmp_path):
    p = tmp_path / "cut.png"
    rng = np.random.default_rng(0)
    Image.fromarray(rng.integers(0, 256, (128, 128, 3), dtype=np.uint8)).save(p)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"cut\.png cannot be decoded"):
        load_photo(p, 64)


def test_too_small(tmp_path):
    p = tmp_path / "tiny.png"
    _solid((40, 40)).save(p)
    with pytest.raises(InputError, match=r"too small: 40x40, need at least 64 px on the shorter side"):
        load_photo(p, 64)
    load_photo(p, 64, min_size=32)  # a lower bound lets it through


@pytest.mark.parametrize("mode,value,ext", [("L", 128, "png"), ("LA", (128, 255), "png"),
                                            ("1", 1, "png"), ("I;16", 3000, "png"),
                                            ("I", 300, "tif"), ("F", 0.5, "tif")])
def test_grayscale_is_refused(tmp_path, mode, value, ext):
    p = tmp_path / f"grey.{ext}"
    Image.new(mode, (64, 64), value).save(p)
    with pytest.raises(InputError, match="grayscale.*colour photo is needed"):
        load_photo(p, 64)


def test_grey_palette_is_refused(tmp_path):
    p = tmp_path / "greypal.png"
    ramp = np.tile(np.arange(64), (64, 1))
    _palette_image(ramp, [(4 * i,) * 3 for i in range(64)]).save(p)
    assert Image.open(p).mode == "P"
    with pytest.raises(InputError, match="grayscale palette image"):
        load_photo(p, 64)


@pytest.mark.parametrize("resolution", [31, 2049, 0, -5])
def test_resolution_out_of_range(tmp_path, resolution):
    p = tmp_path / "ok.png"
    _solid((64, 64)).save(p)
    with pytest.raises(InputError, match=r"resolution must be within \[32, 2048\]"):
        load_photo(p, resolution)


# ---------------------------------------------------------------------------------------------
# Cameras
# ---------------------------------------------------------------------------------------------

def _yaw_camera(deg: float, pitch: float = 0.0) -> torch.Tensor:
    return camera_vector(yaw_pitch_pose(math.radians(deg), pitch))


def _write(tmp_path, obj, name="cam.json"):
    p = tmp_path / name
    p.write_text(json.dumps(obj))
    return p


def test_default_is_frontal():
    c, desc = load_camera(None)
    assert desc == "frontal (default)"
    torch.testing.assert_close(c, frontal_camera(1))


@pytest.mark.parametrize("form", ["list", "camera", "labels"])
def test_json_forms(tmp_path, form):
    c = _yaw_camera(30.0, -0.2)
    values = c[0].tolist()
    obj = {"list": values, "camera": {"camera": values},
           "labels": {"labels": [["img00000.png", values]]}}[form]
    p = _write(tmp_path, obj)
    got, desc = load_camera(p, "whatever.jpg")
    assert got.shape == (1, 25) and got.dtype == torch.float32
    torch.testing.assert_close(got, c)
    expected = f"from {p} (dataset.json entry img00000.png)" if form == "labels" else f"from {p}"
    assert desc == expected


def test_dataset_json_picks_by_name(tmp_path):
    labels = [[f"sub/img{i:05d}.png", _yaw_camera(10.0 * i)[0].tolist()] for i in range(4)]
    p = _write(tmp_path, {"labels": labels}, "dataset.json")
    got, desc = load_camera(p, "/photos/img00002.png")
    torch.testing.assert_close(got, _yaw_camera(20.0))
    assert "entry sub/img00002.png" in desc
    with pytest.raises(InputError, match="4 entries and none is named like the image me.png"):
        load_camera(p, "me.png")
    with pytest.raises(InputError, match="no image name"):
        load_camera(p)


def test_wrong_length(tmp_path):
    p = _write(tmp_path, list(range(16)))
    with pytest.raises(InputError, match=r"cam\.json.*expected 25 numbers \(4x4 cam2world \+ 3x3 intrinsics\), got 16"):
        load_camera(p)
    with pytest.raises(InputError, match="got 3"):
        load_camera(_write(tmp_path, {"camera": [1, 2, 3]}))


def test_non_orthonormal_rotation(tmp_path):
    c = frontal_camera(1)[0].clone()
    c[0] = 1.1  # stretches the camera's x axis
    with pytest.raises(InputError, match="not orthonormal"):
        load_camera(_write(tmp_path, c.tolist()))


def test_bad_last_row(tmp_path):
    c = frontal_camera(1)[0].clone()
    c[12] = 0.5
    with pytest.raises(InputError, match=r"last row of cam2world must be \(0, 0, 0, 1\)"):
        load_camera(_write(tmp_path, c.tolist()))


def test_bad_intrinsics(tmp_path):
    c = frontal_camera(1)[0].clone()
    c[16] = -4.0
    with pytest.raises(InputError, match="positive focal"):
        load_camera(_write(tmp_path, c.tolist()))


def test_non_finite(tmp_path):
    c = frontal_camera(1)[0].tolist()
    c[3] = float("nan")
    with pytest.raises(InputError, match="non-finite"):
        load_camera(_write(tmp_path, c))  # json.dumps writes NaN, which json.loads accepts


def test_not_json(tmp_path):
    p = tmp_path / "cam.json"
    p.write_text("{not json")
    with pytest.raises(InputError, match=r"cam\.json: not valid JSON"):
        load_camera(p)
    with pytest.raises(InputError, match="does not exist"):
        load_camera(tmp_path / "missing.json")


@pytest.mark.parametrize("deg", [0.0, 90.0, -45.0, 170.0])
def test_camera_yaw_degrees(deg):
    assert camera_yaw_degrees(_yaw_camera(deg)) == pytest.approx(deg, abs=1e-3)
    assert camera_yaw_degrees(_yaw_camera(deg, -0.2)) == pytest.approx(deg, abs=1e-3)
    # float32 poses: cos(π/2) is not exactly 0, hence the tolerance.
    assert camera_yaw_degrees(frontal_camera(1)) == pytest.approx(0.0, abs=1e-4)
