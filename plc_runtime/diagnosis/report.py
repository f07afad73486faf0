"""Readable report and figure of a :class:`~plc_runtime.diagnosis.Diagnosis` (no file I/O:
the caller prints the text and saves the figure)."""

from __future__ import annotations

import textwrap
from typing import TYPE_CHECKING, Any

import numpy as np

from . import Diagnosis
from .hgrid import REL_RATES
from .signals import Array

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def _iv(name: str, iv: object, unit: str = "%") -> str:
    v, lo, hi = iv.value, iv.low, iv.high  # type: ignore[attr-defined]
    return f"{name} = {v:.2f} {unit} [{lo:.2f}, {hi:.2f}]"


def text_report(d: Diagnosis) -> str:
    o = d.oscillation
    lines = [
        f"verdict: {d.verdict.upper()}  ({d.reason})",
        f"data: {d.n_samples} samples at {d.dt:g} s ({d.n_samples * d.dt:.0f} s); "
        f"{d.loop_type} loop ({d.loop_type_source}), process treated as {d.process}",
    ]
    q = d.quality
    if q is not None:
        lines.append(
            f"quality: window {q.window[0]}..{q.window[1]} ({q.window_samples} samples, "
            f"{q.window_samples * q.dt_s:.0f} s); flags: {', '.join(q.flags) or 'none'}; "
            f"distinct PV values {100 * q.pv_distinct_share:.0f} %, PV step {q.pv_step:.3g}"
        )
    ep, ka, ya = d.episodes, d.kano, d.yamashita
    if ep is not None and ka is not None and ya is not None:
        band = "-" if not np.isfinite(ep.apparent_band_pct) else f"{ep.apparent_band_pct:.1f} %"
        lines += [
            f"  stick-slip episodes: {ep.episodes} ({ep.per_hour:.1f}/h), "
            f"{100 * ep.travel_share:.0f} % of the OP travel inside them, apparent band {band}",
            f"  Kano 2004 stuck ratio: {ka.rho:.2f} ({ka.note})",
            f"  Yamashita 2006 ratio: {ya.rho:.2f}",
        ]
    hg = d.hgrid
    if hg is not None and np.isfinite(hg.reduction):
        lines.append(
            f"  Hammerstein grid (after Srinivasan et al. 2005): a dead band of "
            f"{hg.band:.2f} ({100 * hg.band_share:.0f} % of the OP range) cuts the linear model's "
            f"residual by {100 * hg.reduction:.1f} % (likelihood ratio {hg.lr:.1f})"
        )
        per_rate = [
            f"{100 * rel:.0f} / {100 * lin:.0f} % at {'the recorded rate' if r == 1 else f'1/{r}'}"
            for r, rel, lin in zip(REL_RATES, hg.relative, hg.linear_share, strict=True)
            if np.isfinite(rel) and np.isfinite(lin)
        ]
        if per_rate:
            weighed = "not weighed: integrating" if d.process == "integrating" else "weighed"
            lines.append(
                "    of what the OP explains beyond the PV's own past, the band takes / the "
                f"linear model explains: {', '.join(per_rate)} ({weighed})"
            )
    lines += [
        f"oscillation (control error, Thornhill 2003): {o.reason}; period {o.period_s:.1f} s, "
        f"amplitude {o.amplitude:.3g}, regularity r = {o.regularity:.2f} (> 1), "
        f"{o.cycles:.1f} periods, noise {o.noise_std:.3g}",
    ]
    if d.horch is not None:
        h = d.horch
        lines.append(
            f"  Horch 1999 CCF: {h.decision}; dphi = {h.dphi:.2f} rad "
            f"(tau_l {h.tau_left_s:.1f} s, tau_r {h.tau_right_s:.1f} s); {h.threshold}"
        )
    if d.curve_fit is not None:
        c = d.curve_fit
        lines.append(
            f"  He 2007 curve fit on {c.signal.upper()}: {c.decision}; SI = {c.stiction_index:.2f} "
            f"over {c.half_cycles} half cycles; {c.threshold}"
        )
    if d.curve_fit_other is not None:
        c = d.curve_fit_other
        lines.append(f"    (same test on {c.signal.upper()}: SI = {c.stiction_index:.2f}, no vote)")
    if d.bicoherence is not None:
        b = d.bicoherence
        w = (
            f"; apparent stiction (ellipse width along OP) {b.apparent_stiction_pct:.1f} %"
            if np.isfinite(b.apparent_stiction_pct)
            else ""
        )
        lines.append(
            f"  Choudhury bicoherence: {b.decision}; NGI = {b.ngi:.4f}, NLI = {b.nli:.3f} "
            f"({b.segments} segments, decimation {b.decimation}), even/odd harmonic ratio "
            f"{b.even_odd_ratio:.3f} (< 0.1: symmetric, test blind){w}; {b.threshold}"
        )
    i = d.identification
    if i is not None:
        lines += [
            f"quantification (Hammerstein, {i.model} stiction + FOPDT, differential evolution, "
            "approx. 95 % profile intervals)"
            + (
                ""
                if d.verdict == "stiction"
                else f" -- read with care, the verdict is {d.verdict!r}"
            )
            + ":",
            f"  {_iv('S', i.S)}, {_iv('J', i.J)}",
            f"  {_iv('fs', i.fs)}, {_iv('fd', i.fd)}",
            f"  gain K = {i.gain:.3g} PV/%, {_iv('tau', i.tau_s, 's')}, "
            f"dead time {i.delay_s:.1f} s",
            f"  fit R2 = {i.r2:.4f} (linear model without stiction: {i.r2_linear:.4f}); "
            f"{i.n_samples} samples, {i.evaluations} model evaluations",
        ]
    return "\n".join(lines)


def figure(d: Diagnosis, t: Array, sp: Array, pv: Array, op: Array) -> Figure:
    """Trends, PV-OP phase plot with the fitted model, and per-test evidence."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 12.5), layout="constrained")
    gs = fig.add_gridspec(4, 3, width_ratios=[1.5, 1.0, 1.0], height_ratios=[1.0, 1.0, 1.0, 0.8])
    ax1 = fig.add_subplot(gs[0, 0])
    ax2 = fig.add_subplot(gs[1, 0], sharex=ax1)
    ax3 = fig.add_subplot(gs[0:2, 1])
    ax5 = fig.add_subplot(gs[0:2, 2])
    ax4 = fig.add_subplot(gs[3, :])
    _episode_view(fig.add_subplot(gs[2, 0:2]), d, t, pv, op)
    _op_dpv_view(fig.add_subplot(gs[2, 2]), d, op, pv)
    ident = d.identification
    ax1.plot(t, pv, lw=0.8, label="PV")
    ax1.plot(t, sp, lw=1.0, color="k", ls="--", label="SP")
    ax2.plot(t, op, lw=0.8, color="tab:orange", label="OP")
    if ident is not None:
        tw = t[ident.start : ident.start + ident.n_samples]
        k0 = ident.scored_from  # the unscored burn-in's model PV is not drawn
        ax1.plot(tw[k0:], ident.fitted_pv[k0:], lw=0.8, color="tab:red", label="model PV")
        ax2.plot(tw, ident.stem, lw=0.8, color="tab:green", label="model stem")
    ax1.set_ylabel("PV, SP")
    ax2.set_ylabel("OP, stem (%)")
    ax2.set_xlabel("time (s)")
    ax1.legend(loc="upper right", fontsize=8)
    ax2.legend(loc="upper right", fontsize=8)
    ax1.set_title(f"verdict: {d.verdict}", loc="left", fontweight="bold")
    # phase plot over the identification window (or the last part of the record)
    n = ident.n_samples if ident is not None else min(pv.size, 3000)
    s0 = ident.start if ident is not None else pv.size - n
    ax3.plot(op[s0 : s0 + n], pv[s0 : s0 + n], lw=0.5, color="tab:blue", label="data")
    if ident is not None:
        k0 = ident.scored_from
        ax3.plot(op[s0 + k0 : s0 + n], ident.fitted_pv[k0:], lw=0.8, color="tab:red",
                 label="fitted model")  # fmt: skip
    b = d.bicoherence
    if b is not None and b.ellipse is not None:
        x0, y0, a1, a2, ang = b.ellipse
        if d.quality is not None and d.quality.window_samples > 0:
            # centred on the plotted stretch (the fit's centre is the analysed window's mean)
            a, e = d.quality.window
            x0 += float(np.nanmean(op[s0 : s0 + n]) - np.nanmean(op[a:e]))
            y0 += float(np.nanmean(pv[s0 : s0 + n]) - np.nanmean(pv[a:e]))
        th = np.linspace(0, 2 * np.pi, 200)
        ex = x0 + a1 * np.cos(th) * np.cos(ang) - a2 * np.sin(th) * np.sin(ang)
        ey = y0 + a1 * np.cos(th) * np.sin(ang) + a2 * np.sin(th) * np.cos(ang)
        ax3.plot(ex, ey, color="k", lw=1.0, ls=":", label="ellipse (band-passed data)")
    ax3.set_xlabel("OP (%)")
    ax3.set_ylabel("PV")
    ax3.set_title("PV-OP phase plot")
    ax3.legend(fontsize=8)
    if ident is not None:
        ax5.plot(op[s0 : s0 + n], ident.stem, lw=0.8, color="tab:green")
        lo = float(np.clip(op[s0 : s0 + n], 0, 100).min())
        hi = float(np.clip(op[s0 : s0 + n], 0, 100).max())
        ax5.plot([lo, hi], [lo, hi], lw=0.6, color="0.6", ls="--", label="healthy valve")
        ax5.set_title(
            f"identified valve: S = {ident.S.value:.1f} %, J = {ident.J.value:.1f} %", fontsize=10
        )
        ax5.legend(fontsize=8)
    else:
        ax5.text(0.5, 0.5, "no identification", ha="center", va="center")
    ax5.set_xlabel("OP (%)")
    ax5.set_ylabel("model stem (%)")
    ax4.axis("off")
    text = "\n".join(
        textwrap.fill(line, 190, subsequent_indent="      ") for line in text_report(d).splitlines()
    )
    ax4.text(0.0, 1.0, text, va="top", ha="left", family="monospace", fontsize=7.5)
    return fig


def _episode_view(ax: Any, d: Diagnosis, t: Array, pv: Array, op: Array) -> None:
    """PV and OP over the analysed window with the stick-slip episodes shaded."""
    q, p, ep = d.quality, d.proxy, d.episodes
    if q is None or p is None or ep is None or q.window_samples == 0:
        ax.text(0.5, 0.5, "no analysed window", ha="center", va="center")
        return
    a, b = q.window
    ax.plot(t[a:b], pv[a:b], lw=0.7, label="PV")
    ax2 = ax.twinx()
    ax2.plot(t[a:b], op[a:b], lw=0.7, color="tab:orange", label="OP")
    # the proxy's indices count samples at the evidence's sample time (block means of a
    # record faster than the fitted sample times)
    k = max(1, round((d.evidence_dt or d.dt) / d.dt))
    for s0, s1 in zip(ep.starts, ep.stops, strict=True):
        i0, i1 = (min(a + k * (p.lag + i), t.size - 1) for i in (s0, s1))
        ax.axvspan(t[i0], t[i1], color="tab:red", alpha=0.15, lw=0)
    ax.set_title(
        f"stick-slip episodes (shaded): {ep.episodes}, "
        f"{100 * ep.travel_share:.0f} % of the OP travel",
        fontsize=10,
    )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("PV")
    ax2.set_ylabel("OP (%)")


def _op_dpv_view(ax: Any, d: Diagnosis, op: Array, pv: Array) -> None:
    """OP(k-1) against dPV(k) over the analysed window (a sticky valve: dPV ~ 0 over a band
    of OP, then large steps; a healthy one: a cloud around a line)."""
    q = d.quality
    if q is None or q.window_samples < 3:
        ax.text(0.5, 0.5, "no analysed window", ha="center", va="center")
        return
    a, b = q.window
    u = op[a : b - 1]
    dy = np.diff(pv[a:b])
    ax.plot(u, dy, ".", ms=2, color="tab:blue")
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.set_xlabel("OP(k-1) (%)")
    ax.set_ylabel("dPV(k)")
    ax.set_title("OP - dPV", fontsize=10)
