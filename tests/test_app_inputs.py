"""Refusals of bad input in the web workbench's panel (issue 15): every bad value is refused in words next to its
control, Plan starts nothing, and the value stays as it was typed (never rewritten)."""

from __future__ import annotations

import pytest
import viser

from workbench.app.inputs import RefusalError, field_refusals, parse_budget, parse_seed, problem_refusals
from workbench.app.server import build_app, refusal


@pytest.mark.parametrize(("text", "words"), [
    ("1e9", "above the maximum of 3600 s"),
    ("100000", "above the maximum of 3600 s"),
    ("1,5", "use a point for decimals (1.5)"),
    ("0", "below the minimum of 0.1 s"),
    ("-5", "below the minimum of 0.1 s"),
    ("abc", "is not a number"),
    ("", "enter a number of seconds"),
    ("inf", "is not a number"),
    ("nan", "is not a number"),
    ("1_0", "is not a number"),
    ("5 s", "is not a number"),
    ("1e999", "above the maximum"),
    (True, "expected a number"),
])
def test_bad_budgets_are_refused_in_words(text, words):
    with pytest.raises(RefusalError) as exc:
        parse_budget(text)
    assert words in str(exc.value)


@pytest.mark.parametrize(("text", "value"), [("5", 5.0), (" 2.5 ", 2.5), ("0.1", 0.1), ("3600", 3600.0),
                                             ("1e1", 10.0), (".5", 0.5), (600.0, 600.0), (7, 7.0)])
def test_good_budgets_are_taken_as_typed(text, value):
    assert parse_budget(text) == value


@pytest.mark.parametrize("text", ["1.5", "-1", "abc", "2147483648", "1e3", "", 2.5, False])
def test_bad_seeds_are_refused(text):
    with pytest.raises(RefusalError):
        parse_seed(text)


def test_good_seeds():
    assert parse_seed("0") == 0 and parse_seed(" 42 ") == 42 and parse_seed(7) == 7 and parse_seed(3.0) == 3
    assert parse_seed(str(2**31 - 1)) == 2**31 - 1


SHIPPED = ("B", "M", "T")  # the shipped scene's compartments


def test_problem_refusals_name_the_control():
    assert problem_refusals("B", "T", "explicit", "flat", SHIPPED) == {}
    assert "same compartment" in problem_refusals("M", "M", "explicit", "euclidean", SHIPPED)["goal"]
    assert "explicit representation" in problem_refusals("B", "T", "implicit", "flat", SHIPPED)["metric"]
    assert set(problem_refusals("X", "T", "sideways", "flat", SHIPPED)) == {"start", "representation"}
    assert set(field_refusals({"start": "B", "goal": "B", "representation": "implicit", "metric": "flat",
                               "budget": "abc", "seed": "-1"}, SHIPPED)) == {"goal", "metric", "budget", "seed"}


# --------------------------------------------------------------------------------------------------- panel


@pytest.fixture(scope="module")
def app(ws, tmp_path_factory):
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = build_app(server, ws, sessions_dir=tmp_path_factory.mktemp("sessions"))
    yield app
    app.close()
    server.stop()


def _plan_is_refused(app, words: str) -> None:
    started = app.runner.jobs_started
    app.panel.plan_button.value = True
    assert app.runner.jobs_started == started and not app.runner.busy
    assert app.notifications[-1][0] == "Error" and words in app.notifications[-1][1]
    assert app.panel.status.content.startswith("**Error:**") and words in app.panel.status.content


@pytest.mark.parametrize(("text", "words"), [("1e9", "above the maximum"), ("1,5", "use a point for decimals"),
                                             ("0", "below the minimum"), ("-5", "below the minimum"),
                                             ("100000", "above the maximum"), ("abc", "is not a number")])
def test_a_bad_budget_is_refused_next_to_it_and_kept_as_typed(app, text, words):
    p = app.panel
    p.start.value, p.goal.value, p.representation.value, p.metric.value = "B", "T", "explicit", "euclidean"
    p.budget.value = text
    assert p.budget_refusal.visible and words in p.budget_refusal.content  # shown as soon as it is typed
    assert "role='alert'" in p.budget_refusal.content
    _plan_is_refused(app, words)
    assert p.budget.value == text  # never rewritten
    p.budget.value = "5"
    assert not p.budget_refusal.visible
    assert p.problem()["budget"] == 5.0


def test_a_refusal_escapes_what_was_typed(app):
    p = app.panel
    p.budget.value = "<b>x</b>"
    assert "<b>x</b>" not in p.budget_refusal.content and "&lt;b&gt;" in p.budget_refusal.content
    p.budget.value = "5"


def test_same_start_and_goal_is_refused_next_to_the_goal(app):
    p = app.panel
    p.representation.value, p.metric.value, p.budget.value = "explicit", "euclidean", "5"
    p.start.value = p.goal.value = "M"
    assert p.goal_refusal.visible and "same compartment" in p.goal_refusal.content
    _plan_is_refused(app, "same compartment")
    p.compare_button.value = True
    assert app.runner.jobs_started == 0 and "same compartment" in app.notifications[-1][1]
    assert (p.start.value, p.goal.value) == ("M", "M")
    p.goal.value = "T"
    assert not p.goal_refusal.visible


def test_flat_with_implicit_is_refused_and_not_rewritten(app):
    p = app.panel
    p.start.value, p.goal.value, p.budget.value = "B", "T", "5"
    p.representation.value, p.metric.value = "explicit", "flat"
    assert not p.metric_refusal.visible
    p.representation.value = "implicit"
    assert p.metric.value == "flat" and "flat" in p.metric.options  # kept, and refused in words
    assert p.metric_refusal.visible and "explicit representation" in p.metric_refusal.content
    _plan_is_refused(app, "explicit representation")
    p.metric.value = "kinetic"
    assert not p.metric_refusal.visible
    p.representation.value = "explicit"


def test_a_bad_seed_is_refused_next_to_it(app):
    p = app.panel
    p.start.value, p.goal.value, p.budget.value = "B", "T", "5"
    p.seed.value = "1.5"
    assert p.seed_refusal.visible and "whole number" in p.seed_refusal.content
    _plan_is_refused(app, "whole number")
    assert p.seed.value == "1.5"
    p.seed.value = "0"
    assert not p.seed_refusal.visible


def test_the_browser_may_only_send_text_to_the_budget(app):
    p = app.panel
    assert refusal(p.budget, {"value": "1,5"}) is None  # the text arrives as typed; the panel judges it
    assert "expected text" in refusal(p.budget, {"value": 5})
    assert "expected text" in refusal(p.budget, {"value": "9" * 300})
