"""Shared fixtures: the real MHR reference data (read in place) and an isolated import cache."""
from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pytest

# Progress lines in logs come every 10 s of work: on a loaded machine a command of the tests may
# take that long, and its stderr is checked line by line. The progress tests set their own interval.
os.environ["MHR_PROGRESS_INTERVAL"] = "86400"

ROOT = Path(__file__).resolve().parents[1]

def _find_reference() -> Path:
    """``$MHR_REFERENCE``, else ``../shared/reference/mhr`` beside the checkout (no machine-specific paths)."""
    if os.environ.get("MHR_REFERENCE"):
        return Path(os.environ["MHR_REFERENCE"]).resolve()
    return (ROOT / ".." / "shared" / "reference" / "mhr").resolve()


REFERENCE = _find_reference()
SAM3D = ("img_subj00", "img_subj01")


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Keep the tests' FBX import cache out of the user's cache folder."""
    os.environ["MHR_CACHE_DIR"] = str(tmp_path_factory.mktemp("mhr-cache"))


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    """``../shared/reference/mhr`` (or ``$MHR_REFERENCE``); tests skip only when it is absent."""
    if not (REFERENCE / "lod6.fbx").is_file():
        pytest.skip(f"MHR reference data not found at {REFERENCE} (../shared is absent)")
    return REFERENCE


@pytest.fixture(scope="session")
def lod6_model(reference_dir: Path):
    """The real MHR LOD6 rig (no corrective second layer in the shared set)."""
    from mhr_cli.assets import load_model

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(reference_dir, lod=6)


@pytest.fixture(scope="session")
def sam3d_outputs(reference_dir: Path) -> dict[str, dict[str, np.ndarray]]:
    """The real SAM 3D Body outputs, by name."""
    out = {}
    for name in SAM3D:
        with np.load(reference_dir / "sam3d_body_outputs" / f"{name}.npz") as z:
            out[name] = {k: z[k] for k in z.files}
    return out


def camera_to_model(points_m: np.ndarray) -> np.ndarray:
    """SAM 3D Body camera frame (x, -y, -z, metres) → model frame (cm)."""
    return np.asarray(points_m, dtype=np.float64) * np.array([1.0, -1.0, -1.0]) * 100.0


@pytest.fixture(scope="session")
def default_model():
    """The embedded default model at LOD1 (built by the sample-assets generator)."""
    from mhr_cli.assets import available_lods, default_assets_dir, load_model

    if not available_lods(default_assets_dir()):
        pytest.fail("the embedded default model is missing from sample_assets/ (regenerate it: mhr sample)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(None, lod=1)


# -- the fast subset -------------------------------------------------------------------------
# `python -m pytest -m "not slow and not blender"` runs every module's unit tests in a few minutes
# (README, Verification); `.ci/run` runs everything. These are slow: whole files (real readers in
# other programs, every documented shell example, cross-engine byte checks, full regeneration) and
# the tests measured at 2 s or more in a CI run (a parametrised test by its name, all its cases,
# unless one case is named).
SLOW_FILES = ("tests/interop/", "tests/test_docs.py", "tests/test_determinism.py")
SLOW_TESTS = frozenset({
    "tests/test_animate_batch.py::test_a_corrupt_clip_fails_alone",
    "tests/test_animate_batch.py::test_a_dask_local_cluster_gives_the_sequential_bytes",
    "tests/test_animate_batch.py::test_two_local_workers_give_the_sequential_bytes",
    "tests/test_bvh.py::test_cli_export_bvh",
    "tests/test_convert.py::test_a_shared_identity_sequence_is_never_worse_than_each_frame_alone_with_that_identity",
    "tests/test_convert.py::test_cli_roundtrip",
    "tests/test_convert.py::test_roundtrip_default_model",
    "tests/test_convert.py::test_roundtrip_real_lod6",
    "tests/test_distributed.py::test_a_worker_killed_mid_job_is_retried_elsewhere",
    "tests/test_distributed.py::test_cli_export_on_a_scheduler_address_and_env",
    "tests/test_distributed.py::test_cli_fit_in_chunks_on_local_cluster",
    "tests/test_distributed.py::test_mixed_batch_on_the_cluster_is_byte_identical",
    "tests/test_distributed.py::test_an_interrupted_run_leaves_nothing",
    "tests/test_distributed.py::test_the_client_publishes_and_never_after_the_interrupt",
    "tests/test_distributed.py::test_the_pool_parent_publishes_and_never_after_the_interrupt",
    "tests/test_distributed.py::test_a_task_that_ends_after_its_client_was_interrupted_removes_its_staging",
    "tests/test_distributed_fit.py::test_stitched_fit_matches_the_one_chain_fit",
    "tests/test_evaluation_threads.py::test_one_and_two_blas_threads_give_the_same_bytes",
    "tests/test_export.py::test_default_model_every_lod_validates",
    "tests/test_export.py::test_folder_batch_with_one_failure_and_report",
    "tests/test_export.py::test_manifest",
    "tests/test_export.py::test_parallel_jobs_match_serial",
    "tests/test_export.py::test_same_bytes_from_separate_processes",
    "tests/test_export.py::test_sigterm_mid_batch_leaves_only_complete_files",
    "tests/test_fbx_export.py::test_cli_writes_fbx_per_lod",
    "tests/test_fbx_export.py::test_deterministic_bytes",
    "tests/test_fbx_export.py::test_metres_keep_the_numbers",
    "tests/test_fbx_export.py::test_round_trip_through_both_readers",
    "tests/test_fbx_export.py::test_shared_rig_options",
    "tests/test_fbx_export.py::test_standard_skeletons",
    "tests/test_fbx_export.py::test_unit_range_keeps_every_weight_in_unit_interval",
    "tests/test_fit.py::test_sequence_warm_start_and_single_identity",
    "tests/test_fit_normal.py::test_block_normal_equations_equal_the_dense_products",
    "tests/test_fit_normal.py::test_fits_are_deterministic",
    "tests/test_full_disk.py::test_a_file_size_limit_is_exit_5",
    "tests/test_gltf.py::test_all_zero_blendshape_is_a_valid_empty_target",
    "tests/test_gltf.py::test_correctives_as_morph_targets",
    "tests/test_gltf.py::test_default_model_round_trip",
    "tests/test_model.py::test_parallel_first_loads_share_the_cache_safely",
    "tests/test_motion_camera.py::test_command_line_errors",
    "tests/test_motion_cli.py::test_a_long_gap_gives_segments",
    "tests/test_motion_cli.py::test_animation_files",
    "tests/test_motion_cli.py::test_bad_input_names_the_file_and_writes_nothing",
    "tests/test_motion_cli.py::test_options_are_checked_before_any_work",
    "tests/test_motion_cli.py::test_parameter_files",
    "tests/test_motion_cli.py::test_same_input_same_bytes",
    "tests/test_motion_memory.py::test_memory_per_frame_is_bounded",
    "tests/test_motion_pipeline.py::test_other_filters_also_halve_the_error",
    "tests/test_motion_world.py::test_a_moving_camera_with_its_trajectory_keeps_a_standing_person_still",
    "tests/test_motion_world.py::test_a_pitched_camera_gives_an_upright_body_on_a_level_floor",
    "tests/test_motion_world.py::test_a_rolled_camera_and_a_walk",
    "tests/test_motion_world.py::test_planting_adds_no_jitter_on_a_rolled_camera_walk",
    "tests/test_motion_world.py::test_no_transient_at_the_ends",
    "tests/test_motion_world.py::test_the_smoother_dominates_the_textbook_one",
    "tests/test_packaging.py::test_the_distribution_is_mhr_cli_and_never_pulls_the_official_mhr",
    "tests/test_packaging.py::test_the_tool_runs_beside_the_official_package",
    "tests/test_resume.py::test_a_ctrl_c_while_pool_workers_start_prints_one_line",
    "tests/test_resume.py::test_a_dying_pool_worker_is_replaced_and_bounded",
    "tests/test_resume.py::test_client_sigkill_then_resume_redoes_only_unfinished_jobs",
    "tests/test_resume.py::test_resume_skips_only_matching_finished_jobs",
    "tests/test_retarget.py::test_cli_reports_the_fold_error",
    "tests/test_retarget.py::test_mixamo_in_usd_keeps_its_names",
    "tests/test_sample_assets.py::test_lod_is_a_closed_manifold_surface",
    "tests/test_sample_generator.py::test_full_regeneration_matches_the_committed_files",
    "tests/test_sample_generator.py::test_meshing_is_deterministic_and_closed",
    "tests/test_sample_uvs.py::test_coarse_lods_keep_the_layout",
    "tests/test_shard.py::test_three_shards_are_the_whole_batch",
    "tests/test_usd.py::test_all_registered_validators_report_nothing",
    "tests/fuzz/test_fuzz.py::test_reader_survives_generated_inputs[camera]",
    "tests/fuzz/test_fuzz.py::test_reader_survives_generated_inputs[fbx]",
})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:  # noqa: ARG001
    """Mark the slow tests (see :data:`SLOW_TESTS`)."""
    slow = pytest.mark.slow
    for item in items:
        nodeid = item.nodeid
        if nodeid.startswith(SLOW_FILES) or nodeid in SLOW_TESTS or nodeid.split("[")[0] in SLOW_TESTS:
            item.add_marker(slow)
