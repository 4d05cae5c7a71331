"""Where the networks run: --device auto|cpu|cuda on train, eval, sample and improve.

The CPU stays the default and gives exactly the results of a run without a device choice; a
device that is not there is refused in one line. (No GPU test runs here: CI has none.)"""

import json

import pytest
import torch

from app import cli
from policy import device
from policy.policy import load


def test_cpu_is_the_default_and_auto_finds_what_torch_sees():
    assert device.resolve("cpu") == torch.device("cpu")
    assert device.resolve("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(device.DeviceError, match="device must be one of"):
        device.resolve("tpu")


def test_training_on_the_cpu_device_gives_the_same_weights(tmp_path, capsys):
    base = ["train", "--model", "light", "--patch", "4", "--iters", "3", "--val-every", "3", "--json"]
    assert cli.main([*base, "-o", str(tmp_path / "a")]) == 0
    assert cli.main([*base, "--device", "cpu", "-o", str(tmp_path / "b")]) == 0
    a, b = load(tmp_path / "a" / "last.pt"), load(tmp_path / "b" / "last.pt")
    for (ka, va), (kb, vb) in zip(a.net.state_dict().items(), b.net.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb), ka
    capsys.readouterr()
    assert cli.main(["sample", "--policy", str(tmp_path / "a" / "last.pt"), "--target", "-0.1", "0.25", "--n", "4",
                     "--no-execute", "--device", "auto", "--json"]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    ref = a.sample([[-0.1, 0.25]] * 4, seed=0)
    assert s["forces"] == [[[round(float(v), 4) for v in row] for row in seq] for seq in ref.forces]


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU: asking for one is not an error here")
@pytest.mark.parametrize("argv", [
    ["train", "--iters", "1", "--device", "cuda", "-o", "{tmp}/t"],
    ["eval", "--policy", "flow", "--n", "2", "--device", "cuda"],
    ["sample", "--policy", "flow", "--target", "-0.1", "0.25", "--n", "2", "--device", "cuda"],
])
def test_asking_for_a_gpu_that_is_not_there_is_one_line_and_exit_2(tmp_path, capsys, argv):
    assert cli.main([a.replace("{tmp}", str(tmp_path)) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no CUDA device" in err and "--device cpu" in err
