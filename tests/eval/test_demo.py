"""The demo's two modes: the newcomer demo's compact worlds build and keep the aliasing; the settings."""

from __future__ import annotations

import pytest

from vlmgloc.eval.demo import COMPACT_WORLDS, DOMAINS, full_settings, quick_settings


@pytest.mark.parametrize("domain", DOMAINS)
def test_compact_worlds_build_and_are_smaller_than_the_full_ones(domain):
    from vlmgloc.sim.config import default_sim_config
    from vlmgloc.sim.simulate import STREAM_WORLD, make_world, stream

    full = make_world(default_sim_config(domain), stream(1, STREAM_WORLD))
    compact = make_world(default_sim_config(domain, **COMPACT_WORLDS[domain]), stream(1, STREAM_WORLD))
    assert compact.structure.size < 0.75 * full.structure.size
    assert 0 < len(compact.objects) < len(full.objects)
    kinds = {o.cls for o in compact.objects}
    assert ("chair" in kinds and "monitor" in kinds) if domain == "lab" else "product" in kinds


def test_the_newcomer_demo_keeps_every_row_and_the_full_protocol_is_the_papers():
    demo, full = quick_settings(), full_settings(["all"])
    assert demo.compact and demo.kidnap and not demo.paper_lora and demo.methods == full.methods
    assert (demo.trajectories, demo.runs, demo.kidnap_trajectories) == (4, 2, 3)
    assert not full.compact and full.paper_lora and (full.trajectories, full.runs) == (20, 5)
    assert full.ablations == ("all",) and full.kidnap_trajectories is None


def test_the_compact_lab_has_room_for_a_kidnapped_robot(tmp_path):
    """The full-size 8 m kidnap distance found no landing pose in the 12 m lab; the demo's 5 m does."""
    from vlmgloc.eval.demo import simulate_once

    trajectories = quick_settings().kidnap_trajectories  # 3: the third found no pose 8 m away (seed 2)
    assert trajectories is not None
    folder = simulate_once("lab", tmp_path / "lab-kidnap", trajectories, kidnap=True, world=COMPACT_WORLDS["lab"])
    assert (folder / "dataset.yaml").is_file() and "kidnap" in (folder / "dataset.yaml").read_text()
