"""One error vocabulary (issue 14): every code the service answers with has one HTTP status
(``service.errors.ERROR_STATUS``), a row in docs/service.md's error table with that status, and its own
exception class in the SDK; the planner's codes all map into it; and the statuses written at the raise sites
agree with the table."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from clients.errors import APIStatusError, ServerError, error_class
from planner.errors import ERRORS_BY_CODE, BudgetExceededError, PlannerTimedOutError
from service.errors import ERROR_STATUS, PLANNER_CODES, PLANNER_ERRORS, RETRY_AFTER_CODES, api_error, from_code

ROOT = Path(__file__).resolve().parents[2]
#: codes a worker reports that are the service's own, not the planner's
WORKER_CODES = {"timeout", "cancelled", "internal"}


def docs_table() -> dict[str, int]:
    """code -> status from the table under "## Errors" in docs/service.md."""
    text = (ROOT / "docs" / "service.md").read_text()
    section = text.split("## Errors", 1)[1].split("\n## ", 1)[0]
    rows: dict[str, int] = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 3 or not cells[0].startswith("`"):
            continue
        codes = re.findall(r"`([a-z_]+)`", cells[0])
        statuses = [int(s) for s in re.findall(r"\b(\d{3})\b", cells[1])]
        assert codes and statuses, line
        if len(statuses) == 1:
            statuses *= len(codes)
        assert len(statuses) == len(codes), line
        rows.update(zip(codes, statuses))
    return rows


def test_every_code_has_a_documented_status_and_the_docs_no_other_code() -> None:
    documented = docs_table()
    assert documented == ERROR_STATUS


@pytest.mark.parametrize("code", sorted(ERROR_STATUS))
def test_every_code_has_its_own_client_exception(code: str) -> None:
    status = ERROR_STATUS[code]
    cls = error_class(code, status)
    assert issubclass(cls, APIStatusError) and cls.default_code == code, (code, cls)
    assert issubclass(cls, ServerError) == (status >= 500), (code, cls)


def test_the_planner_codes_all_map_into_the_table() -> None:
    assert set(PLANNER_CODES) == set(ERRORS_BY_CODE)
    for planner_code, code in PLANNER_CODES.items():
        assert PLANNER_ERRORS[planner_code] == (ERROR_STATUS[code], code)
    # the time budget is a budget (same code) with a class of its own, which the worker tells apart
    assert issubclass(PlannerTimedOutError, BudgetExceededError) and PlannerTimedOutError.code == "budget_exceeded"


def test_pool_and_store_exceptions_map_through_the_table() -> None:
    from service.pool import DeadlineExceeded, Overloaded, PoolClosed, WorkerCrashed
    from service.store import StoreUnavailable

    for exc, code in ((Overloaded("x"), "overloaded"), (DeadlineExceeded("x"), "timeout"),
                      (WorkerCrashed("x"), "worker_crashed"), (PoolClosed("x"), "shutting_down"),
                      (StoreUnavailable("x"), "store_unavailable")):
        err = api_error(exc, retry_after_s=7)
        assert err is not None and err.code == code and err.status == ERROR_STATUS[code]
        assert (err.headers == {"Retry-After": "7"}) == (code in RETRY_AFTER_CODES)
    assert api_error(ValueError("a bug")) is None
    assert from_code("overloaded", "m", retry_after_s=3).headers == {"Retry-After": "3"}


def test_the_statuses_at_the_raise_sites_agree_with_the_table() -> None:
    """Every ``ApiError(<status>, "<code>", ...)`` written in service/ uses a code of the table with its
    status; every code a worker reports (``Failed("<code>", ...)``) is a planner code or the service's own."""
    sites = 0
    for path in sorted((ROOT / "service").rglob("*.py")):
        text = path.read_text()
        for status, code in re.findall(r'ApiError\(\s*(\d{3}),\s*"([a-z_]+)"', text):
            sites += 1
            assert code in ERROR_STATUS, f"{path.name}: code {code!r} is not in ERROR_STATUS"
            assert ERROR_STATUS[code] == int(status), f"{path.name}: {code} answered with {status}"
    assert sites >= 20
    worker = (ROOT / "service" / "_worker.py").read_text()
    reported = set(re.findall(r'Failed\(\s*"([a-z_]+)"', worker))
    assert reported and reported <= set(PLANNER_CODES) | WORKER_CODES, reported
