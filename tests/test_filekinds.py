"""File kinds from magic bytes, checked at the door: a wrong kind is one line naming the file,
what it is and what was expected, before any decoder sees it."""

from __future__ import annotations

import gzip
import pickle

import numpy as np
import pytest
import torch
from PIL import Image

from defonet.errors import UserError
from defonet.filekinds import DESCRIPTIONS, require_kind, sniff


@pytest.fixture
def files(tmp_path):
    """One real file of each kind a user might hand in by mistake."""
    made = {}
    made["png"] = tmp_path / "image.png"
    Image.fromarray(np.zeros((4, 4), np.uint16)).save(made["png"])
    made["jpeg"] = tmp_path / "photo.jpg"
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(made["jpeg"])
    made["npy"] = tmp_path / "array.npy"
    np.save(made["npy"], np.zeros((2, 2)))
    made["zip"] = tmp_path / "arrays.npz"
    np.savez(made["zip"], a=np.zeros(2))
    made["checkpoint"] = tmp_path / "generator.pt"
    torch.save({"state_dict": {}}, made["checkpoint"])
    made["pickle"] = tmp_path / "object.pkl"
    made["pickle"].write_bytes(pickle.dumps({"a": 1}, protocol=4))
    made["gzip"] = tmp_path / "data.gz"
    made["gzip"].write_bytes(gzip.compress(b"hello"))
    made["text"] = tmp_path / "camera.yaml"
    made["text"].write_text("fx: 525.0  # focal length, é\n", encoding="utf-8")
    made["empty"] = tmp_path / "empty.yaml"
    made["empty"].write_bytes(b"")
    made["binary"] = tmp_path / "noise.bin"
    made["binary"].write_bytes(bytes(range(256)) * 4)
    return made


def test_each_kind_is_recognised_from_its_bytes(files):
    expected = {"png": "png", "jpeg": "jpeg", "npy": "npy", "zip": "zip", "checkpoint": "zip",
                "pickle": "pickle", "gzip": "gzip", "text": "text", "empty": "empty",
                "binary": "binary"}
    assert {name: sniff(path) for name, path in files.items()} == expected


def test_the_extension_does_not_decide(files, tmp_path):
    renamed = tmp_path / "depth.npy"
    renamed.write_bytes(files["png"].read_bytes())
    assert sniff(renamed) == "png"


def test_a_wrong_kind_is_one_line_naming_what_it_is_and_what_was_expected(files):
    with pytest.raises(UserError) as caught:
        require_kind(files["png"], ("text",), "camera file", "YAML text")
    message = str(caught.value)
    assert message == f"camera file {files['png']} is {DESCRIPTIONS['png']}, not YAML text"
    assert "\n" not in message
    assert require_kind(files["text"], ("text",), "camera file", "YAML text") == "text"


def test_an_unreadable_path_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="cannot read"):
        sniff(tmp_path)  # a folder


@pytest.mark.parametrize("reader, wrong, names", [
    ("camera", "png", "is a PNG image, not YAML text"),
    ("map", "zip", "is a zip archive"),
    ("checkpoint", "text", "is text, not a PyTorch checkpoint"),
    ("checkpoint", "png", "is a PNG image"),
    ("depth_png", "npy", "is a NumPy .npy array, not a PNG"),
    ("depth_npy", "png", "is a PNG image, not a NumPy .npy array"),
    ("depth_png", "jpeg", "is a JPEG image"),
    ("comsol", "zip", "is a zip archive"),
    ("manifest", "pickle", "is a Python pickle, not JSON text"),
])
def test_every_reader_refuses_a_file_of_the_wrong_kind_by_name(files, tmp_path, reader, wrong,
                                                              names):
    from defonet.data.dataset import Dataset
    from defonet.data.importers.comsol import read_comsol_export
    from defonet.geometry.camera import PinholeCamera
    from defonet.geometry.depth import load_depth_image
    from defonet.models.checkpoint import load_generator
    from defonet.planning.terrain import load_terrain

    source = files[wrong].read_bytes()
    suffix = {"camera": ".yaml", "map": ".yaml", "checkpoint": ".pt", "depth_png": ".png",
              "depth_npy": ".npy", "comsol": ".txt"}.get(reader, "")
    target = tmp_path / f"given{suffix}"
    if reader == "manifest":
        (tmp_path / "dataset").mkdir()
        target = tmp_path / "dataset" / "manifest.json"
    target.write_bytes(source)
    read = {"camera": PinholeCamera.from_yaml, "map": load_terrain, "checkpoint": load_generator,
            "depth_png": load_depth_image, "depth_npy": load_depth_image,
            "comsol": read_comsol_export, "manifest": lambda _: Dataset(tmp_path / "dataset")}
    with pytest.raises(UserError) as caught:
        read[reader](target)
    message = str(caught.value)
    assert names in message and str(target) in message and "\n" not in message
