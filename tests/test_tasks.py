"""Tasks: seeded resets are bit-identical, the camera model back-projects correctly."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from evo_aor.sim.episode import simulation_for
from evo_aor.sim.tasks import TASKS, UnknownTaskError, get_task

PAPER_TASKS = ("lift", "pick_place_can", "stack")  # solid objects whose centres the camera faces
VISUAL_GEOM_GROUPS = np.array([0, 1, 1, 0, 0, 0], np.uint8)  # what robosuite draws (collision geoms are group 0)


@pytest.fixture(scope="module", params=sorted(TASKS))
def sim(request):
    return simulation_for(get_task(request.param))


@pytest.fixture(scope="module", params=PAPER_TASKS)
def paper_sim(request):
    return simulation_for(get_task(request.param))


def test_same_seed_gives_the_same_state_whatever_ran_before(sim):
    sim.reset(11)
    first = sim.state_vector()
    rng = np.random.default_rng(0)
    for seed in (3, 4):
        sim.reset(seed)
        for _ in range(20):
            sim.step(rng.uniform(-1, 1, sim.task.action_size))
    sim.reset(11)
    assert np.array_equal(sim.state_vector(), first)
    sim.reset(12)
    assert not np.array_equal(sim.state_vector(), first)


def test_rendered_depth_back_projects_onto_the_surface_a_mujoco_ray_hits(sim):
    sim.reset(3)
    camera = sim.camera()
    _, depth = sim.render()
    rows, cols = (grid.ravel() for grid in np.meshgrid(np.arange(8, 256, 16), np.arange(8, 256, 16), indexing="ij"))
    points = camera.backproject(rows, cols, depth[rows, cols])
    origin = camera.T_cam_to_world[:3, 3]
    model, data = sim.env.sim.model._model, sim.env.sim.data._data
    errors = []
    for point in points:
        ray = (point - origin) / np.linalg.norm(point - origin)
        hit = mujoco.mj_ray(model, data, origin, ray, VISUAL_GEOM_GROUPS, 1, -1, np.zeros(1, np.int32))
        errors.append(abs(np.linalg.norm(point - origin) - hit))
    assert np.median(errors) < 0.005  # edges and see-through geoms disagree; the surface does not


def test_object_centre_back_projects_within_half_a_centimetre(paper_sim):
    sim = paper_sim
    sim.reset(5)
    camera = sim.camera()
    _, depth = sim.render()
    for name, true_pos in sim.truth().object_positions.items():
        rows, cols, z = camera.project(true_pos)
        row, col = int(round(rows[0])), int(round(cols[0]))
        estimate = camera.backproject([row], [col], z)[0]
        assert np.linalg.norm(estimate - true_pos) < 0.005, name
        # The rendered depth at that pixel is the visible surface: in front of the centre, behind
        # it by less than the object's size, along the same ray.
        surface = camera.backproject([row], [col], [depth[row, col]])[0]
        assert 0.0 < z[0] - depth[row, col] < 0.05, name
        assert np.linalg.norm(surface - true_pos) < 0.06, name


def test_top_face_of_cube_from_rendered_depth_within_half_a_centimetre():
    sim = simulation_for(get_task("stack"))
    sim.reset(8)
    camera = sim.camera()
    _, depth = sim.render()
    for name, half_size in (("cubeA", 0.02), ("cubeB", 0.025)):
        top_centre = sim.truth().object_positions[name] + np.array([0.0, 0.0, half_size])
        rows, cols, _ = camera.project(top_centre)
        row, col = int(round(rows[0])), int(round(cols[0]))
        seen = camera.backproject([row], [col], [depth[row, col]])[0]
        assert np.linalg.norm(seen - top_centre) < 0.005, name


def test_images_are_top_down():
    sim = simulation_for(get_task("lift"))
    sim.reset(0)
    rgb, depth = sim.render()
    assert rgb.shape == (256, 256, 3) and depth.shape == (256, 256)
    # agentview looks down at the table: the table (near, bottom rows) is closer than the far wall.
    assert depth[-10:].mean() < depth[:10].mean()


def test_unknown_task_is_a_clear_error():
    with pytest.raises(UnknownTaskError, match="unknown task 'stak'"):
        get_task("stak")
    assert get_task("Pick-Place-Can").name == "pick_place_can"
