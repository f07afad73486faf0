"""Online stiction diagnosis and auto-compensation on a live ``Controller``
(plc_runtime.control.controller).

No transport: a caller (:mod:`plc_runtime.service.diagnosis_service`, for the operations layer)
validates a request body with :class:`DiagnoseRequest` / :class:`AutocompensateRequest`, calls
:func:`diagnose_request` / :func:`autocompensate` with a callback for progress events, and
publishes the returned dict. (This async procedure lived in ``plc_runtime/diagnosis/online.py``
until the diagnosis package was made pure again, issue 25; the diagnosis itself runs in
:func:`plc_runtime.service.diagnosis_worker.diagnose_window`, so this module imports nothing heavy.)

* **Data.** The controller keeps every scan's SP, PV and valve command (the OP the valve gets:
  the PI output after the compensator) in ``Controller.history``
  (a ring of ``RuntimeConfig.history_scans`` scans). :func:`diagnose_live` copies the last
  ``window_scans`` on the event loop (microseconds) and runs :func:`plc_runtime.diagnosis.diagnose`
  (imported there, never on the event loop) in a worker thread (``asyncio.to_thread``) or,
  given an executor, in another process, so the scan task is not held up by the seconds to tens
  of seconds an identification costs (in a thread it still shares the GIL: see
  :func:`diagnose_live`). A window with a bad-quality scan (PV unknown) is refused.
* **Changes.** The compensator is switched with the same entry every other change takes:
  ``Controller.submit(CompensatorChange(...))``, validated at once and installed at the next scan
  boundary, where ``ControlChain.install_compensator`` makes the switch bumpless.
* **The procedure.** Apply, settle, verify, keep or roll back run through one
  :class:`~plc_runtime.control.procedure.Procedure`: waits on scans (no polling, no wall clock),
  every phase bounded by its :class:`~plc_runtime.control.procedure.PhaseLimits` (``settle_scans`` /
  ``verify_scans`` beyond the maxima are refused at once; a phase past ``max_phase_s`` ends the
  run with ``failed`` and a rollback), :meth:`~plc_runtime.control.procedure.Procedure.cancel` from
  ``cmd/autocompensate_cancel`` (outcome ``cancelled``: an applied compensator is rolled back)
  or from an operator's compensator / stiction command (outcome ``interrupted``, "interrupted by
  the operator": nothing is rolled back, the operator's change goes in); a controller that stops
  meanwhile ends the procedure with ``failed``.

Auto-compensation phases, each reported as ``on_event({"phase": ..., "scan": ..., ...})``:
``baseline`` (KPIs of the last ``verify_scans`` with the present compensator), ``diagnose``,
``choose``, ``apply``, ``settle``, ``verify``, then ``keep`` or ``rollback``; the result dict's
``outcome`` is ``kept``, ``rolled_back``, ``not_applied`` (the diagnosis did not say stiction, or
the estimate is unusable), ``superseded`` (the compensator was changed behind the procedure's
back, without an operator's command: it is left alone), ``interrupted``, ``cancelled`` or
``failed``.

**Choice rule** (:func:`choose_compensator`). Srinivasan & Rengaswamy (2005, Ind. Eng. Chem. Res.
44:9164, "a framework for integrating stiction measure and compensation") showed that the
knocker's performance depends mainly on its amplitude and that it must be set from a stiction
estimate instead of left fixed (thesis section 2.1); their estimate is the shape- and model-based
quantification the identification here stands in for. We could not read their coefficient (the
stored text has the abstract only), so the rule is ours, stated as such: knocker amplitude
``a = fs = (S + J)/2`` of the identified Kano parameters (He's static band; the mean of the
break-away jump S and the slip jump J), clipped to ``[min_amplitude, max_amplitude]``, with the
pulse period ``h_k`` and width ``tau = tau_fraction * h_k`` of the request (default 5 s and 50 %,
Table 7.3's timing for the rig's no-offset/overshoot cases). For constant reinforcement (``"cr"``)
the amplitude is the same ``fs``: Ivan & Lakshminarayanan (2009, Ind. Eng. Chem. Res. 48:3474) tie
it to He's static friction band fs (as recalled in shared/stiction-algorithms.md section 7,
unverified). On the rig simulator the procedure reached 90 % of the best hand-set compensator
of Tables 7.3/7.9 in 2 of the 4 Kano cases, 1 of 4 He cases (``sim_rig/autocompensate_check.py``;
docs/diagnosis.md, History, first round: a figure of the first verdict, not re-run since).

**Verification.** The KPIs (``Controller.kpi``, thesis Table 7.9 metrics) over ``verify_scans``
after ``settle_scans`` are compared with the baseline: the change is kept when the variance of
the control error fell by at least ``min_var_reduction_pct``; otherwise the previous compensator
is restored through the same submission (bumpless again).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from concurrent.futures import BrokenExecutor, Executor
from typing import TYPE_CHECKING, Any

import numpy as np

from plc_runtime.control.changes import CompensatorChange
from plc_runtime.control.procedure import LoopPort, Procedure, ProcedureEndedError, spec_dict
from plc_runtime.service.diagnosis_requests import AutocompensateRequest, DiagnoseRequest
from plc_runtime.service.diagnosis_worker import LiveDiagnosis, diagnose_window

if TYPE_CHECKING:
    from plc_runtime.control.controller import Controller

EventCallback = Callable[[dict[str, Any]], None]


class OnlineDiagnosisError(ValueError):
    """The request cannot be served from the controller's present history (say why)."""


class DiagnosisWorkerDiedError(OnlineDiagnosisError):
    """The worker process died during the request (the service starts a new one)."""


def _window(controller: Controller, window_scans: int) -> tuple[np.ndarray, int]:
    """A copy of the last ``window_scans`` rows (SP, PV, OP) and the scan index of the first."""
    hist = controller.history
    if window_scans > hist.n:
        raise OnlineDiagnosisError(
            f"window_scans = {window_scans} exceeds the history kept (history_scans = {hist.n})"
        )
    if hist.count < window_scans:
        raise OnlineDiagnosisError(
            f"only {hist.count} scans recorded so far; window_scans = {window_scans}"
        )
    data = np.array(hist.ordered()[:, -window_scans:], copy=True)
    bad = int(np.count_nonzero(~np.isfinite(data[1])))
    if bad:
        raise OnlineDiagnosisError(
            f"the window holds {bad} bad-quality scans (PV unknown); diagnose a window without"
        )
    return data, hist.count - window_scans


async def diagnose_live(
    controller: Controller,
    window_scans: int,
    settings: Any = None,
    executor: Executor | None = None,
) -> LiveDiagnosis:
    """Diagnose the last ``window_scans`` of the live loop, off the event loop.

    Without ``executor`` the diagnosis runs in a worker thread (``asyncio.to_thread``). The
    identification's Python loops then compete with the scan task for the GIL: measured on the
    loaded 2-core test machine during a full diagnosis, a 10 ms asyncio timer ran late by
    5.3 ms at the median, 15 ms at the 99th percentile and 25 ms at worst (0.2 / 3.8 / 4.8 ms
    with nothing running). With a ``concurrent.futures.ProcessPoolExecutor`` (spawn or
    forkserver) it ran late by 0.2 / 4.4 / 19 ms: pass one where a scan period is short. The
    window and the result are pickled (a few hundred kB). ``settings``: a
    :class:`~plc_runtime.diagnosis.DiagnosisSettings` (None: the library's).
    """
    data, _ = _window(controller, window_scans)
    args = (data[0], data[1], data[2], controller.dt, settings)
    if executor is None:
        return await asyncio.to_thread(diagnose_window, *args)
    loop = asyncio.get_running_loop()
    try:
        return await loop.run_in_executor(executor, diagnose_window, *args)
    except BrokenExecutor as exc:
        raise DiagnosisWorkerDiedError(
            f"the diagnosis worker process died ({type(exc).__name__}); a new one is started "
            "for the next request"
        ) from None


def _with_request(settings: Any, quantify: bool, process: str) -> Any:
    """``settings`` with the request's ``quantify`` and ``process``; without settings, the two
    as a plain dict the worker applies to the library's defaults (so the service need not import
    the diagnosis package to build them)."""
    if settings is None:
        return {"quantify": quantify, "process": process}
    return settings.model_copy(update={"quantify": quantify, "process": process})


def _emit(on_event: EventCallback | None, event: dict[str, Any]) -> None:
    if on_event is not None:
        on_event(event)


def diagnosis_summary(d: LiveDiagnosis) -> dict[str, Any]:
    """The verdict, the oscillation and the estimates, small enough for a progress event."""
    return dict(d.summary)


async def diagnose_request(
    controller: Controller,
    request: DiagnoseRequest,
    settings: Any = None,
    on_event: EventCallback | None = None,
    executor: Executor | None = None,
    cid: str | None = None,
) -> dict[str, Any]:
    """Serve ``cmd/diagnose``: the reply (also the retained ``diagnosis`` payload).

    ``settings`` are the caller's defaults (identification effort); the request sets
    ``quantify`` and ``process``. A request the history cannot serve gives ``ok: false``.
    """
    st = _with_request(settings, request.quantify, request.process)
    scan = controller.scan_count
    _emit(on_event, {"phase": "diagnose", "scan": scan, "window_scans": request.window_scans})
    try:
        d = await diagnose_live(controller, request.window_scans, st, executor)
    except ValueError as exc:  # OnlineDiagnosisError, DiagnosisInputError
        return {"id": cid, "ok": False, "reason": str(exc), "scan": scan}
    return {
        "id": cid,
        "ok": True,
        "reason": None,
        "scan": scan,
        "window": {"first_scan": scan - request.window_scans, "scans": request.window_scans},
        "diagnosis": d.as_dict(),
    }


def choose_compensator(d: LiveDiagnosis, request: AutocompensateRequest) -> CompensatorChange:
    """The compensator for the identified valve (the rule in the module docstring)."""
    S, J = d.summary.get("S"), d.summary.get("J")
    if S is None or J is None:
        raise OnlineDiagnosisError("the diagnosis has no stiction estimate (no identification)")
    fs = 0.5 * (float(S) + float(J))
    if not math.isfinite(fs) or fs <= 0.0:
        raise OnlineDiagnosisError(f"unusable stiction estimate fs = {fs}")
    lo, hi = request.min_amplitude, max(request.min_amplitude, request.max_amplitude)
    a = round(float(np.clip(fs, lo, hi)), 2)
    if request.compensator == "cr":
        return CompensatorChange(name="cr", params={"a": a})
    period = request.period_s
    return CompensatorChange(
        name="knocker",
        params={"a": a, "period_s": period, "tau_s": round(request.tau_fraction * period, 3)},
    )


async def autocompensate(
    controller: Controller,
    request: AutocompensateRequest,
    on_event: EventCallback | None = None,
    settings: Any = None,
    executor: Executor | None = None,
    cid: str | None = None,
    procedure: Procedure | None = None,
) -> dict[str, Any]:
    """Diagnose, choose, apply bumplessly, verify with the KPIs, keep or roll back.

    Returns the final result dict (also the retained ``autocompensate`` payload); every phase is
    reported through ``on_event`` first. ``settings`` are the caller's diagnosis defaults
    (identification effort); quantification is always on here. ``procedure``: the run's
    :class:`~plc_runtime.control.procedure.Procedure` (its ``cancel`` ends it; default: a new one
    with the default maxima).
    """
    proc = procedure or Procedure(LoopPort.of(controller))
    rid = cid
    result: dict[str, Any] = {
        "id": rid,
        "ok": False,
        "outcome": "failed",
        "reason": None,
        "previous": spec_dict(controller.compensator_spec),
        "compensator": None,
        "diagnosis": None,
        "baseline": None,
        "verified": None,
        "var_reduction_pct": None,
        "threshold_pct": request.min_var_reduction_pct,
        "applied_at_scan": None,
        "rolled_back_at_scan": None,
    }

    def event(phase: str, **details: Any) -> None:
        _emit(on_event, {"id": rid, "phase": phase, "scan": controller.scan_count, **details})

    def finish(outcome: str, reason: str | None, ok: bool = False) -> dict[str, Any]:
        result.update(outcome=outcome, reason=reason, ok=ok)
        event("done", outcome=outcome, reason=reason)
        return result

    problem = proc.limit_problem(request.settle_scans, request.verify_scans)
    if problem is not None:
        return finish("failed", problem)
    if request.verify_scans > controller.kpi_buffer.n:
        return finish(
            "failed",
            f"verify_scans = {request.verify_scans} exceeds the KPI window "
            f"(kpi_window = {controller.kpi_buffer.n})",
        )
    baseline = controller.kpi(request.verify_scans)
    if baseline.get("samples", 0.0) < request.verify_scans:
        return finish("failed", f"fewer than {request.verify_scans} good scans for the baseline")
    result["baseline"] = baseline
    event("baseline", kpi=baseline)

    previous = controller.compensator_spec
    applied: Any = None
    try:
        st = _with_request(settings, True, request.process)
        event("diagnose", window_scans=request.window_scans)
        try:
            d = await proc.bounded(
                "diagnose", diagnose_live(controller, request.window_scans, st, executor)
            )
        except ValueError as exc:
            return finish("failed", str(exc))
        result["diagnosis"] = diagnosis_summary(d)
        event("diagnosed", diagnosis=result["diagnosis"])
        if request.require_stiction and d.verdict != "stiction":
            return finish("not_applied", f"verdict {d.verdict!r}: no compensator chosen")
        try:
            change = choose_compensator(d, request)
        except OnlineDiagnosisError as exc:
            return finish("not_applied", str(exc))
        result["compensator"] = {"name": change.name, "params": change.params}
        event("choose", compensator=result["compensator"], rule="a = fs = (S + J)/2")

        previous = controller.compensator_spec
        result["previous"] = spec_dict(previous)
        ack = await proc.apply("apply", change, None if rid is None else f"{rid}/apply")
        if not ack.ok:
            return finish("failed", f"the controller refused the compensator: {ack.reason}")
        applied = controller.compensator_spec
        result["applied_at_scan"] = ack.applied_at_scan
        event("apply", compensator=result["compensator"], applied_at_scan=ack.applied_at_scan)
        event("settle", scans=request.settle_scans)
        await proc.wait_scans("settle", request.settle_scans)
        event("verify", scans=request.verify_scans)
        await proc.wait_scans("verify", request.verify_scans)
    except ProcedureEndedError as end:
        if end.outcome == "interrupted" or not proc.still_installed() or controller._stop.is_set():
            return finish(end.outcome, end.reason)  # the operator's change wins: no rollback
        return await _roll_back(proc, previous, rid, result, finish, end.outcome, end.reason)
    if controller.compensator_spec is not applied:
        return finish("superseded", "the compensator was changed by another command meanwhile")
    verified = controller.kpi(request.verify_scans)
    result["verified"] = verified
    var0, var1 = baseline["var"], verified.get("var", math.nan)
    reduction = 100.0 * (1.0 - var1 / var0) if var0 > 0 else math.nan
    result["var_reduction_pct"] = reduction
    if math.isfinite(reduction) and reduction >= request.min_var_reduction_pct:
        event("keep", var_reduction_pct=reduction, kpi=verified)
        return finish("kept", None, ok=True)
    event("rollback", var_reduction_pct=reduction, kpi=verified)
    return await _roll_back(
        proc,
        previous,
        rid,
        result,
        finish,
        "rolled_back",
        f"Var reduction {reduction:.1f} % below the threshold "
        f"{request.min_var_reduction_pct:.1f} %",
        ok=True,
    )


async def _roll_back(
    proc: Procedure,
    previous: Any,
    rid: str | None,
    result: dict[str, Any],
    finish: Callable[..., dict[str, Any]],
    outcome: str,
    reason: str,
    ok: bool = False,
) -> dict[str, Any]:
    back = CompensatorChange(name=previous.name, params=dict(previous.params))
    try:
        ack = await proc.rollback(back, None if rid is None else f"{rid}/rollback")
    except ProcedureEndedError as end:
        return finish("failed", f"{reason}; {end.reason}")
    if not ack.ok:  # the previous block was valid when installed; say so if it is not now
        return finish("failed", f"{reason}; rollback refused: {ack.reason}")
    result["rolled_back_at_scan"] = ack.applied_at_scan
    return finish(outcome, reason, ok=ok)


__all__ = [
    "DiagnosisWorkerDiedError",
    "OnlineDiagnosisError",
    "autocompensate",
    "choose_compensator",
    "diagnose_live",
    "diagnose_request",
    "diagnosis_summary",
]
