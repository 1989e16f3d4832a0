"""Install-level checks: the pinned stack imports and headless MuJoCo renders on this machine."""

import importlib
import importlib.metadata
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    "module", ["lerobot", "mujoco", "rerun", "sklearn", "torch", "torchvision", "transformers"]
)
def test_core_module_imports(module: str) -> None:
    importlib.import_module(module)


def test_installed_versions_match_the_lock() -> None:
    """A venv that drifted from requirements.lock is not the stack the tests were written for."""
    pinned = {}
    for line in (REPO / "requirements.lock").read_text().splitlines():
        match = re.fullmatch(r"([A-Za-z0-9_.\-]+)==(\S+)", line.strip())
        if match:
            pinned[match[1].lower().replace("_", "-")] = match[2]
    assert pinned["lerobot"] == "0.6.1"
    for name in ("lerobot", "mujoco", "torch", "rerun-sdk", "scikit-learn", "transformers"):
        assert importlib.metadata.version(name) == pinned[name], name


def test_mujoco_renders_one_frame_headless() -> None:
    import mujoco
    import numpy as np

    model = mujoco.MjModel.from_xml_string(
        """<mujoco><worldbody><light pos="0 0 2"/>
        <geom type="box" size=".1 .1 .1" rgba="1 0 0 1"/>
        <camera name="cam" pos="0 -0.6 0.3" xyaxes="1 0 0 0 0.5 1"/></worldbody></mujoco>"""
    )
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, height=64, width=64) as renderer:
        renderer.update_scene(data, camera="cam")
        frame = renderer.render()
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
    red = frame[..., 0].astype(int) - frame[..., 1].astype(int)
    assert (red > 50).mean() > 0.05, "the red box should fill part of the frame"


def test_rerun_records_to_memory() -> None:
    import rerun as rr

    rec = rr.RecordingStream("srpo-install-check")
    stream = rec.memory_recording()
    rec.log("check/value", rr.Scalars(1.0))
    assert len(stream.drain_as_bytes()) > 0


def test_lerobot_dataset_and_policy_factories_import() -> None:
    from lerobot.datasets import LeRobotDataset  # noqa: F401
    from lerobot.policies.act.modeling_act import ACTPolicy  # noqa: F401
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy  # noqa: F401
