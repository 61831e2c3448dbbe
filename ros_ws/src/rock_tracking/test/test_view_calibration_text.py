"""The field view's calibration line (issue 24 §3: an uncalibrated start says so on the field view), built from
the ``vio_fallback`` diagnostics' string values."""

from __future__ import annotations

from rock_tracking.nodes.field_view import calibration_text


def test_uncalibrated_start_names_what_is_still_unobserved() -> None:
    values = {
        "calibration": "uncalibrated: nominal mounting, refined online (wide priors)",
        "calib_converged": "0",
        "calib_lock_s": "12.0",
        "calib_rotation_converged": "1",
        "calib_time_offset_converged": "1",
        "calib_lever_arm_converged": "0",
        "calib_lever_arm_sigma_cm": "5.1",
        "calib_lever_arm_unobserved": "0",
    }
    text = calibration_text(values)
    assert text.startswith("uncalibrated: nominal mounting")
    assert "lever arm (1-sigma 5.1 cm) not yet observed" in text
    assert "rotation" not in text.split(";", 1)[1].split("not yet")[0]


def test_without_online_refinement_the_label_alone() -> None:
    assert calibration_text({"calibration": "file tablet.yaml"}) == "file tablet.yaml"
