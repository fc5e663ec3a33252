"""Simulation mode: the HMI hands each human goal to the simulated human on
hrc/<cell>/sim/<agent>/… and relays its progress and result (stamped by the sim's clock)."""
from __future__ import annotations

import threading
import time

from playwright.sync_api import expect

from harness import wait_until

SIM_EPOCH = 1_600_000_000.0  # the fake simulator's clock: far from the wall clock, so relaying is visible


class FakeSimHuman:
    """Plays the simulated human on the bus: answers a goal after 0.2 s; goals named hold-*
    stay at 25 % until cancelled."""

    def __init__(self, probe, agent: str):
        self.probe = probe
        self.key = lambda what: probe.key("sim", agent, what)
        self.started: dict[str, float] = {}
        self.sim_time = 0.0
        self.lock = threading.Lock()

    def attach(self) -> None:
        self.probe.listen(self.key("goal"), "executor_goal", self.on_goal)
        self.probe.listen(self.key("cancel"), "executor_cancel", self.on_cancel)

    def on_goal(self, key, goal) -> None:
        gid = goal["goal_id"]
        with self.lock:
            if gid in self.started:
                return
            self.sim_time += 10.0
            self.started[gid] = t0 = SIM_EPOCH + self.sim_time
        if gid.startswith("hold"):
            self.progress(gid, 0.25, t0)
            return
        threading.Timer(0.1, self.progress, (gid, 0.5, t0 + 0.1)).start()
        threading.Timer(0.2, self.result, (gid, 1, t0, t0 + 0.2)).start()

    def on_cancel(self, key, msg) -> None:
        t0 = self.started.get(msg["goal_id"])
        if t0 is not None:
            self.result(msg["goal_id"], 0, t0, t0 + 1.5, "cancelled in the simulator")

    def progress(self, gid, p, t) -> None:
        self.probe.publish(self.key("progress"), {"goal_id": gid, "progress": p, "t": t, "detail": "walking"},
                           "executor_progress")

    def result(self, gid, outcome, t_start, t_end, reason=None) -> None:
        msg = {"goal_id": gid, "outcome": outcome, "t_start": t_start, "t_end": t_end}
        if reason:
            msg["reason"] = reason
        self.probe.publish(self.key("result"), msg, "executor_result")


def test_simulated_human_answers_through_the_hmi(hmi, probe, page, make_goal):
    h = hmi(HRC_HMI_MODE="simulation", HRC_HMI_PIN="", HRC_HMI_SIM_RESEND_S="0.3")
    result_key, progress_key = h.goal_key("result"), h.goal_key("progress")
    probe.listen(result_key, "executor_result")
    probe.listen(progress_key, "executor_progress")

    # a goal sent before the simulated human is there: the HMI re-sends it until it answers
    probe.publish(h.goal_key(), make_goal("s-0", duration_planned=3.0), "executor_goal")
    probe.publish(h.goal_key(), make_goal("s-1", "pick_blue_box"), "executor_goal")  # queued behind s-0
    wait_until(lambda: (h.state(None)["current"] or {}).get("goal_id") == "s-0", 5, what="s-0 current")
    # malformed answers on the sim keys are rejected; the HMI keeps serving
    errors_key = probe.key("errors", h.identity)
    probe.listen(errors_key, "error_reply")
    probe.publish(probe.key("sim", "human_right_arm", "result"), {"goal_id": "s-0", "outcome": 3})
    probe.publish(probe.key("sim", "human_right_arm", "progress"), {"goal_id": "s-0", "progress": 1.5})
    probe.wait(errors_key, count=2)
    assert h.state(None)["current"]["goal_id"] == "s-0"

    sim = FakeSimHuman(probe, "human_right_arm")
    sim.attach()

    r0 = probe.wait(result_key, lambda m: m["goal_id"] == "s-0")
    t0 = sim.started["s-0"]
    assert r0 == {"goal_id": "s-0", "outcome": 1, "t_start": t0, "t_end": t0 + 0.2, "duration_planned": 3.0}
    p0 = probe.wait(progress_key, lambda m: m["goal_id"] == "s-0" and m["progress"] == 0.5)
    assert p0["t"] == t0 + 0.1  # progress relayed as the simulator stamped it
    r1 = probe.wait(result_key, lambda m: m["goal_id"] == "s-1")
    assert r1["outcome"] == 1 and r1["t_start"] == sim.started["s-1"] and r1["t_end"] == sim.started["s-1"] + 0.2

    # the page needs no PIN here (none set); it shows the simulated human's progress live, no buttons
    probe.publish(h.goal_key(), make_goal("hold-1", "place_white_box"), "executor_goal")
    page.goto(h.url)
    expect(page.locator("#app")).to_be_visible()
    expect(page.locator("#mode")).to_be_visible()
    expect(page.locator("#task-name")).to_have_text("place_white_box")
    expect(page.locator("#status-note")).to_contain_text("25 %")
    expect(page.locator("#actions")).to_be_hidden()
    with h.client(None) as api:
        r = api.post("/api/done", json={"goal_id": "hold-1"})
        assert r.status_code == 409 and "simulation" in r.json()["detail"]

    # cancel is forwarded; the simulated human's result is relayed
    probe.publish(h.goal_key("cancel"), {"goal_id": "hold-1", "reason": "test"}, "executor_cancel")
    rh = probe.wait(result_key, lambda m: m["goal_id"] == "hold-1")
    assert rh["outcome"] == 0 and rh["reason"] == "cancelled in the simulator"
    assert rh["t_start"] == sim.started["hold-1"]
    expect(page.locator("#idle")).to_be_visible()

    # a finished goal_id sent again is answered by the HMI itself, with the same result
    probe.publish(h.goal_key(), make_goal("s-0", duration_planned=3.0), "executor_goal")
    assert probe.wait(result_key, lambda m: m["goal_id"] == "s-0", count=2) == r0
    time.sleep(0.3)
    assert [m["goal_id"] for m in probe.seen(result_key)].count("s-1") == 1
    with sim.lock:
        assert set(sim.started) == {"s-0", "s-1", "hold-1"}  # each goal started once in the simulator


def test_cancel_without_an_answer_from_the_simulator_ends_the_goal(hmi, probe, make_goal):
    h = hmi(HRC_HMI_MODE="simulation", HRC_HMI_SIM_CANCEL_GRACE_S="0.5")  # PIN set: the API needs it
    result_key = h.goal_key("result")
    probe.listen(result_key, "executor_result")
    probe.listen(probe.key("sim", "human_right_arm", "cancel"), "executor_cancel")
    probe.publish(h.goal_key(), make_goal("lost"), "executor_goal")
    wait_until(lambda: (h.state()["current"] or {}).get("goal_id") == "lost", 5, what="goal current")
    probe.publish(h.goal_key("cancel"), {"goal_id": "lost", "reason": "timeout"}, "executor_cancel")
    forwarded = probe.wait(probe.key("sim", "human_right_arm", "cancel"))
    assert forwarded == {"goal_id": "lost", "reason": "timeout"}
    assert h.state()["current"]["cancelling"] is True
    r = probe.wait(result_key, lambda m: m["goal_id"] == "lost", timeout=5)
    assert r["outcome"] == 0 and "did not answer" in r["reason"]
