"""Dynamic resolution of the map raster (rock_tracking.overlay.detail.DetailController)."""

from __future__ import annotations

import pytest

from rock_tracking.overlay.config import OverlayError
from rock_tracking.overlay.detail import DetailController

PERIOD_NS = 33_333_333  # 30 Hz


def feed(ctl: DetailController, costs: list[float], start: int = 0, period_ns: int = PERIOD_NS) -> list[float]:
    """The scale chosen after each frame of ``costs`` [ms]."""
    return [ctl.update(start + k * period_ns, c) for k, c in enumerate(costs)]


def test_a_renderer_within_budget_keeps_full_detail() -> None:
    ctl = DetailController(budget=0.5)
    assert set(feed(ctl, [12.0] * 200)) == {1.0}  # 12 ms of a 33 ms period: under the 16.7 ms budget
    assert ctl.switches == 0
    assert ctl.period_ms == pytest.approx(33.33, abs=0.01)


def test_over_budget_halves_the_raster_and_holds_it() -> None:
    ctl = DetailController(budget=0.5, hold_frames=30, settle_frames=5, warm_up_frames=0)
    out = feed(ctl, [25.0] * 5)
    assert out[-1] == 0.5  # the first decision after settle_frames
    assert ctl.switches == 1 and ctl.last_cost_ms == pytest.approx(25.0)
    # cheap frames now, but low detail is held for hold_frames before full detail is tried again
    out = feed(ctl, [2.0] * 40, start=5 * PERIOD_NS)
    assert out[:29] == [0.5] * 29 and out[29:] == [1.0] * 11
    assert ctl.switches == 2


def test_no_flapping_between_the_levels() -> None:
    """Half detail costing 10 ms is above 0.45 x the 16.7 ms budget: full detail (about twice that) would not
    fit, so the controller stays at half; at 6 ms it returns."""
    ctl = DetailController(budget=0.5)
    feed(ctl, [22.0] * 10)
    assert ctl.detail == 0.5
    feed(ctl, [10.0] * 300, start=10 * PERIOD_NS)
    assert ctl.detail == 0.5 and ctl.switches == 1
    feed(ctl, [6.0] * 40, start=310 * PERIOD_NS)
    assert ctl.detail == 1.0 and ctl.switches == 2


def test_a_single_slow_frame_switches_only_when_it_costs_several_periods() -> None:
    """The budget holds the CPU time over ~a second (30 frames): after 8 ms frames one 60 ms frame keeps full
    detail; one that takes the short average (weight 0.2) over a whole period, 150 ms, halves the raster."""
    for spike, switched in ((150.0, True), (60.0, False)):
        ctl = DetailController(budget=0.5, smoothing=0.2)
        costs = [8.0] * 50
        costs[25] = spike
        assert (0.5 in feed(ctl, costs)) is switched, spike


def test_the_period_follows_the_stamps_and_ignores_gaps_and_jumps() -> None:
    ctl = DetailController()
    feed(ctl, [5.0] * 20, period_ns=66_666_667)  # 15 Hz
    assert ctl.period_ms == pytest.approx(66.67, abs=0.01)
    ctl.update(10**12, 5.0)  # a gap of minutes (or a replayed bag starting over): not a period
    ctl.update(10, 5.0)  # back in time
    assert ctl.period_ms == pytest.approx(66.67, abs=0.01)
    # at 15 Hz 25 ms is within budget (33 ms), at 30 Hz it is not
    assert set(feed(ctl, [25.0] * 50, start=2 * 10**12, period_ns=66_666_667)) == {1.0}


@pytest.mark.parametrize(
    "kwargs", [{"budget": 0.0}, {"budget": 1.5}, {"low_detail": 1.0}, {"recover": 1.0}, {"hold_frames": 0}]
)
def test_bad_settings_are_refused(kwargs) -> None:
    with pytest.raises(OverlayError):
        DetailController(**kwargs)


def test_full_detail_that_does_not_fit_again_is_tried_less_and_less_often() -> None:
    """Half detail costs 7 ms (under 0.45 x the 16.7 ms budget), full detail 18 ms (over it): without a backoff
    the resolution would flip every 36 frames. Each failed try doubles the hold at half detail."""
    ctl = DetailController(budget=0.5, hold_frames=30, max_hold_frames=120, warm_up_frames=0)
    holds, low_run = [], 0
    for k in range(1200):
        cost = 18.0 if ctl.detail == 1.0 else 7.0
        detail = ctl.update(k * PERIOD_NS, cost)
        if detail < 1.0:
            low_run += 1
        elif low_run:
            holds.append(low_run)
            low_run = 0
    assert holds[:4] == [30, 60, 120, 120]  # then it stays at the longest hold
    # a full-detail stretch that lasts (the machine got quieter) resets the hold
    ctl = DetailController(budget=0.5, hold_frames=30, max_hold_frames=120, warm_up_frames=0)
    k = 0

    def run(n: int, full: float, low: float) -> None:
        nonlocal k
        for _ in range(n):
            ctl.update(k * PERIOD_NS, full if ctl.detail == 1.0 else low)
            k += 1

    run(36, 18.0, 7.0)  # down after settle_frames, hold 30, up
    assert ctl.detail == 1.0
    run(10, 18.0, 7.0)  # a failed try: the next hold is 60
    assert ctl.detail == 0.5 and ctl._hold == 60
    run(61, 10.0, 7.0)  # up after the hold; full detail at 10 ms lasts 300 frames, then costs 18 ms
    run(300, 10.0, 7.0)
    assert ctl.detail == 1.0
    run(70, 18.0, 7.0)
    assert ctl.detail == 0.5 and ctl._hold == 30


def test_cpu_time_within_budget_keeps_full_detail_through_slow_wall_times() -> None:
    """The budget holds the CPU time: 10 ms of CPU in 25 ms of wall time (a busy machine, still within the 33 ms
    period) keeps full detail; a renderer whose frames take longer than the period in wall time falls behind
    and halves the raster, and returns once its wall time is back under recover x the period."""
    ctl = DetailController(budget=0.5, warm_up_frames=0)
    assert {ctl.update(k * PERIOD_NS, 10.0, 25.0) for k in range(200)} == {1.0}
    assert ctl.switches == 0 and ctl.wall_ms == pytest.approx(25.0)
    out = [ctl.update((200 + k) * PERIOD_NS, 10.0, 40.0) for k in range(10)]
    assert out[-1] == 0.5 and ctl.switches == 1 and ctl.last_wall_ms > 33.3
    out = [ctl.update((210 + k) * PERIOD_NS, 5.0, 20.0) for k in range(60)]
    assert set(out) == {0.5}  # 20 ms is over 0.45 x 33 ms: full detail would not keep up
    out = [ctl.update((270 + k) * PERIOD_NS, 5.0, 10.0) for k in range(60)]
    assert out[-1] == 1.0 and ctl.switches == 2


def test_behind_must_be_positive() -> None:
    with pytest.raises(OverlayError):
        DetailController(behind=0.0)


def feed_arrivals(ctl: DetailController, frames: list[tuple[float, float, float]], start: int = 0) -> list[float]:
    """Frames (cpu ms, wall ms, arrival lateness after the stamp ms) one period apart: the scales chosen."""
    return [
        ctl.update(start + k * PERIOD_NS, cpu, wall, start + k * PERIOD_NS + int(late * 1e6))
        for k, (cpu, wall, late) in enumerate(frames)
    ]


def test_slow_wall_times_without_a_backlog_keep_full_detail() -> None:
    """12 ms of CPU in 34 ms of wall time (a loaded machine), each frame taken as promptly as the last: the renderer
    keeps up, so full detail stays (the wall time alone halved the raster for 94 % of the frames in the graph)."""
    ctl = DetailController(budget=0.5, warm_up_frames=0)
    assert set(feed_arrivals(ctl, [(12.0, 34.0, 5.0)] * 300)) == {1.0}
    # a camera that starts sending its frames 200 ms after their stamps (a stalled bag player) is no backlog of the
    # renderer's either while the renderer has time to spare
    assert set(feed_arrivals(ctl, [(12.0, 14.0, 205.0)] * 300, start=300 * PERIOD_NS)) == {1.0}
    assert ctl.switches == 0


def test_a_stall_the_renderer_catches_up_keeps_full_detail() -> None:
    """A 300 ms stall: the next frames come late and slow, then the backlog drains 20 ms a frame."""
    ctl = DetailController(budget=0.5, warm_up_frames=0)
    frames = [(12.0, 14.0, 5.0)] * 50
    frames += [(12.0, 300.0, 300.0)] + [(12.0, 14.0, 300.0 - 20.0 * k) for k in range(1, 15)]
    frames += [(12.0, 14.0, 5.0)] * 50
    assert set(feed_arrivals(ctl, frames)) == {1.0}


def test_a_renderer_that_falls_behind_halves_the_raster() -> None:
    """40 ms of wall time per 33 ms frame: every frame is taken 7 ms later than the one before. Once the last 15
    frames were all over 3 periods late, the raster is halved; at half detail the backlog drains and once the
    frames are prompt and cheap again, full detail returns. The stamps starting over (a looped bag) restart
    the lateness reference."""
    ctl = DetailController(budget=0.5, warm_up_frames=0)
    out = feed_arrivals(ctl, [(12.0, 40.0, 5.0 + 7.0 * k) for k in range(60)])
    k_down = out.index(0.5)
    assert 28 <= k_down <= 40  # 100 ms of backlog after ~14 frames, and 15 frames of it
    assert ctl.last_reason == "wall" and ctl.lag_ms > 100.0
    out = feed_arrivals(ctl, [(5.0, 8.0, 5.0)] * 80, start=60 * PERIOD_NS)
    assert out[-1] == 1.0 and ctl.last_reason == "recovered"
    # after a jump of the stamps a frame as late as the backlog was is the new reference
    out = feed_arrivals(ctl, [(12.0, 34.0, 900.0)] * 100, start=10**12)
    assert set(out) == {1.0}


def test_a_burst_of_costly_frames_does_not_keep_half_detail_for_good() -> None:
    """Full detail costs 13.6 ms (under the 16.7 ms budget), half detail 9.9 ms (decode, encode and blend do not
    shrink with the raster); five 30 ms frames keep full detail, a second of them halves the raster, and once
    the hold is over full detail returns, its long-run cost fitting the budget (`rockar bench system` kept half
    detail for 1285 of 1541 frames after one burst). A renderer whose full detail costs 17.5 ms stays at half."""
    ctl = DetailController(budget=0.5, warm_up_frames=0)
    out = feed_arrivals(ctl, [(13.6, 16.0, 2.0)] * 200 + [(30.0, 33.0, 2.0)] * 5 + [(13.6, 16.0, 2.0)] * 100)
    assert set(out) == {1.0}  # five frames over the budget: the second's average is not
    out = feed_arrivals(ctl, [(30.0, 33.0, 2.0)] * 40 + [(9.9, 12.0, 2.0)] * 100, start=305 * PERIOD_NS)
    assert 0.5 in out[:40] and out[-1] == 1.0 and ctl.last_reason == "recovered"
    ctl = DetailController(budget=0.5, warm_up_frames=0)
    out = feed_arrivals(ctl, [(17.5, 20.0, 2.0)] * 50 + [(9.9, 12.0, 2.0)] * 300)
    assert out[-1] == 0.5 and ctl.switches == 1
