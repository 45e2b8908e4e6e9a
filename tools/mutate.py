#!/usr/bin/env python
"""Plant listed bugs one at a time and check that the tests named for each catch it.

Each mutation of :data:`MUTATIONS` is (name, file, exact old text, new text, tests): the old text
must occur exactly once in the file (else the list is stale and the run stops). The tree is
copied once to a temporary folder (the tracked and untracked-but-not-ignored files); each
mutation is planted in the copy, its tests run there with ``pytest -x -q`` (the copy first on
the import path), and the file is restored from the original bytes before the next one. The
working tree itself is never written, so it stays clean whatever happens (Ctrl-C included); the
copy is removed at the end.

    python tools/mutate.py [--list] [--only NAME ...] [--no-baseline] [--timeout S]

First (unless --no-baseline) the union of the named tests runs on the unchanged copy: they must
pass, or a "caught" would mean nothing. Then one line per mutation: caught / MISSED, seconds,
the tests run and the first failure pytest reported; at the end the totals. Exit status 1 if
any mutation was missed (or the baseline failed). Grow the list with each new module: a bug a
tired hand could write, and the test that must catch it.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def M(name, file, old, new, *tests):
    return {"name": name, "file": file, "old": old, "new": new, "tests": list(tests)}


T_JUDGE = "tests/test_judge.py"
T_RD = "tests/test_rd.py"
MUTATIONS = [
    # 1. judge(): what each codec is given, and the reference's independent capture.
    M("judge: EOB encodes the converged capture", "slfcl/report/judge.py",
      "rows.append(_codec_row(cname, instances[cname], ratio, given, converged,",
      "rows.append(_codec_row(cname, instances[cname], ratio, converged if cname == 'eob' else given, converged,",
      f"{T_JUDGE}::test_every_codec_row_is_re_derived_from_its_config_and_the_given_input"),
    M("judge: the baselines get the raw input, EOB the denoised", "slfcl/report/judge.py",
      "rows.append(_codec_row(cname, instances[cname], ratio, given, converged,",
      "rows.append(_codec_row(cname, instances[cname], ratio, given if cname == 'eob' else inputs, converged,",
      f"{T_JUDGE}::test_with_denoising_every_codec_gets_the_denoised_input"),
    M("judge: the converged capture taken with the input's seed", "slfcl/report/judge.py",
      "conv = cached_capture(scene, cache_dir, texels, angular, ref_spp, ref_seed, objects, progress)",
      "conv = cached_capture(scene, cache_dir, texels, angular, ref_spp, seed, objects, progress)",
      f"{T_JUDGE}::test_the_converged_capture_has_its_own_seed_and_samples"),
    M("judge: the converged capture at the input's spp", "slfcl/report/judge.py",
      "conv = cached_capture(scene, cache_dir, texels, angular, ref_spp, ref_seed, objects, progress)",
      "conv = cached_capture(scene, cache_dir, texels, angular, spp, ref_seed, objects, progress)",
      f"{T_JUDGE}::test_the_converged_capture_has_its_own_seed_and_samples"),
    # 10a. a reference image rendered from the noisy input: 0.1-0.2 dB, within a loose tolerance.
    M("judge: the reference image rendered from the input", "slfcl/report/judge.py",
      "conv_r = Renderer(converged, device=device)",
      "conv_r = Renderer({k: converged[k].with_radiance(0.98 * converged[k].radiance + 0.02 * inputs[k].radiance) for k in converged}, device=device)",
      f"{T_JUDGE}::test_image_psnr_and_snr_recomputed_independently"),
    M("judge: SNR vs input against the converged SLF", "slfcl/report/judge.py",
      "snr_input_db=slf_snr(given, decoded), snr_conv_transfer_db",
      "snr_input_db=slf_snr(converged, decoded), snr_conv_transfer_db",
      f"{T_JUDGE}::test_every_codec_row_is_re_derived_from_its_config_and_the_given_input"),
    M("judge: summary compares with the best other's worst", "slfcl/report/judge.py",
      "best = max(others, key=lambda r: r[\"image_psnr_db\"])",
      "best = min(others, key=lambda r: r[\"image_psnr_db\"])",
      f"{T_JUDGE}::test_summary_compares_eob_with_the_best_other_within_budget"),
    M("judge: common_texels keeps a texel valid in one capture only", "slfcl/report/judge.py",
      "both = a.mask & b.mask", "both = a.mask | b.mask",
      f"{T_JUDGE}::test_common_texels_and_bad_input"),
    # 2. tools/bench_images.py: what it hands judge, and what it prints.
    M("bench_images: input and converged swapped", "tools/bench_images.py",
      "res = judge.judge(inp, pair[\"converged\"], pair.get(\"views\", pair[\"gbuffer\"])",
      "res = judge.judge(pair[\"converged\"], inp, pair.get(\"views\", pair[\"gbuffer\"])",
      "tests/test_tools.py::test_bench_images_prints_what_judge_computes"),
    M("bench_images: --denoise ignored in --both", "tools/bench_images.py",
      "modes = [False, True] if a.both else [a.denoise]", "modes = [False, False] if a.both else [a.denoise]",
      "tests/test_tools.py::test_bench_images_prints_what_judge_computes"),
    M("bench_images: the summary figures rounded to 0.1 dB", "tools/bench_images.py",
      "print(f\"{k}: {judge.fmt(v)}\"", "print(f\"{k}: {judge.fmt(v, 1)}\"",
      "tests/test_tools.py::test_bench_images_prints_what_judge_computes"),
    M("bench_budgets: converged SNR against the noisy input", "tools/bench_budgets.py",
      "r = run(codec, noisy, ratio, clean)", "r = run(codec, noisy, ratio, noisy)",
      "tests/test_tools.py::test_bench_budgets_prints_what_rate_and_metrics_compute"),
    M("bench_budgets: the reach measured on the noisy object", "tools/bench_budgets.py",
      "r = run(codec, clean, ratio, clean)", "r = run(codec, noisy, ratio, clean)",
      "tests/test_tools.py::test_bench_budgets_prints_what_rate_and_metrics_compute"),
    M("bench_codec: --snr prints the first encode's file", "tools/bench_codec.py",
      "data, codec, trials = rate.encode_to_snr(codec, slf, a.snr, tol_db=0.1)",
      "_, codec, trials = rate.encode_to_snr(codec, slf, a.snr, tol_db=0.1)",
      "tests/test_tools.py::test_bench_codec_prints_what_the_codec_makes"),
    M("bench_codec: the ratio without the container's header", "tools/bench_codec.py",
      "print(f\"ratio: {slf.nbytes / len(data):.1f}\")", "print(f\"ratio: {slf.nbytes / (len(data) - 64):.1f}\")",
      "tests/test_tools.py::test_bench_codec_prints_what_the_codec_makes"),
    M("bench_variance: the high capture with the low one's seed", "tools/bench_variance.py",
      "high = capture_slf(scene, angular=ang, spp=a.high, seed=2, progress=False)",
      "high = capture_slf(scene, angular=ang, spp=a.high, seed=1, progress=False)",
      "tests/test_tools.py::test_bench_variance_prints_what_two_independent_captures_give"),
    M("bench_variance: the prediction without the high capture's variance", "tools/bench_variance.py",
      "pred = (low[k].variance[m].astype(np.float64) + high[k].variance[m]).sum((1, 2, 3))",
      "pred = low[k].variance[m].astype(np.float64).sum((1, 2, 3))",
      "tests/test_tools.py::test_bench_variance_prints_what_two_independent_captures_give"),
    M("bench_compare: the SNR difference of the first budget only", "tools/bench_compare.py",
      "figures[f\"eob_minus_{other}_db\"] = float(np.mean(d)) if len(d) == len(labels) else float(\"nan\")",
      "figures[f\"eob_minus_{other}_db\"] = float(d[0]) if len(d) == len(labels) else float(\"nan\")",
      "tests/test_tools.py::test_bench_compare_prints_what_the_files_give"),
    M("bench_compare: the image figure from the SNRs", "tools/bench_compare.py",
      "d = [by[(\"eob\", b)][\"psnr_vs_raw_db\"] - by[(\"cpca\", b)][\"psnr_vs_raw_db\"] for b in labels",
      "d = [by[(\"eob\", b)][\"snr_db\"] - by[(\"cpca\", b)][\"snr_db\"] for b in labels",
      "tests/test_tools.py::test_bench_compare_prints_what_the_files_give"),
    # 3. the noise support when codes() picks the coefficients.
    M("rd.codes: the noise support ignored when picking", "slfcl/eob/rd.py",
      "e_pick = np.where(cand.support[cand.pair_slot[alloc.pair[hs]]], e, -1.0)", "e_pick = e",
      f"{T_RD}::test_noise_support_matches_its_definition"),
    # 4. the floor over the live exemplars only.
    M("rd.support_floor: the live exemplars ignored", "slfcl/eob/rd.py",
      "        f = np.where(live[cand.pair_ex], f, np.inf)\n", "        f = f\n",
      f"{T_RD}::test_support_floor_is_what_no_allocation_keeps"),
    # 5. which cluster counts meet the shared target.
    M("eob: every cluster count counted as meeting the target", "slfcl/eob/encoder.py",
      "bool(alloc[\"t\"] > 0)}", "bool(alloc[\"t\"] >= 0)}",
      f"{T_RD}::test_auto_clusters_at_a_tolerance_only_the_least_floor_meets"),
    # 6. the measured default kappa.
    M("rd: SUPPORT_KAPPA 4 -> 2", "slfcl/eob/rd.py", "SUPPORT_KAPPA = 4.0", "SUPPORT_KAPPA = 2.0",
      f"{T_RD}::test_support_kappa_is_the_documented_default_and_leaves_out_more_as_it_grows"),
    M("eob: noise_kappa's default not the measured one", "slfcl/eob/codec.py",
      "noise_kappa=rd.SUPPORT_KAPPA,", "noise_kappa=3.0,",
      f"{T_RD}::test_support_kappa_is_the_documented_default_and_leaves_out_more_as_it_grows"),
    # 7. the denoiser's clamp.
    M("denoise: the clamp at 1 sigma, not k", "slfcl/denoise.py",
      "sd = np.sqrt(slf.variance[v].astype(np.float64)) * float(clamp_sigma)",
      "sd = np.sqrt(slf.variance[v].astype(np.float64)) * 1.0",
      "tests/test_denoise.py::test_clamp_sigma_keeps_values_within_k_standard_errors_and_helps_on_glossy_lobes"),
    # 8. the coef_map padding mask.
    M("format.read_coefficients: padding mask one bit short", "slfcl/eob/format.py",
      "np.uint8((1 << (8 - nv % 8)) - 1)", "np.uint8((1 << (7 - nv % 8)) - 1)",
      "tests/test_coefficients.py::test_damaged_sections_are_refused_by_the_decoder_and_the_renderer"),
    # 9. the cell cache's windows (speed only: the fallback keeps the image exact).
    M("cells.cl: the cell cache's margin not applied below", "cl_kernels/cells.cl",
      "const int i0 = max(i_lo - margin, 0)", "const int i0 = max(i_lo, 0)",
      "tests/test_cache_hits.py"),
    M("cells.cl: one-row cache windows", "cl_kernels/cells.cl",
      "i1 = min(i_hi + margin, M1 - 1);", "i1 = i0;",
      "tests/test_cache_hits.py"),
    M("render: the cache's default margin 0", "slfcl/render.py",
      "need_stride: int = 4, margin: int = 1", "need_stride: int = 4, margin: int = 0",
      "tests/test_cache_hits.py"),
    M("render: the cache's default stride 8", "slfcl/render.py",
      "need_stride: int = 4, margin: int = 1", "need_stride: int = 8, margin: int = 1",
      "tests/test_cache_hits.py"),
    M("render: the cell cache run though the shader declares none", "slfcl/render.py",
      "self.cell_cache = bool(cell_cache) and self.shader.cells is not None",
      "self.cell_cache = bool(cell_cache) and self.codec_id != 'raw'",
      "tests/test_render.py::test_the_renderer_runs_the_passes_the_shader_declares"),
    M("cl.KeptBuffers: a kept buffer not grown for a larger frame", "slfcl/cl.py",
      "if buf is None or buf.size < nbytes:", "if buf is None:",
      "tests/test_runtime.py::test_kept_buffers_reuse_grow_and_copy_both_ways"),
    M("measure.image_psnr: the exposure ignored", "slfcl/report/measure.py",
      "pairs = [(tonemap(r, exposure), tonemap(i, exposure))", "pairs = [(tonemap(r), tonemap(i))",
      "tests/test_report.py::test_one_image_psnr_for_the_report_and_the_judge"),
    # 10b. an encoder that overspends (half the error budget).
    M("encoder: the drop target halved (overspend)", "slfcl/eob/encoder.py",
      "drop = budget.drop * a[\"target\"]", "drop = 0.5 * budget.drop * a[\"target\"]",
      f"{T_RD}::test_size_falls_monotonically_with_the_rate_knob"),
    # Others in rd, noise, denoise, quant, format.
    M("rd.candidates: kappa fixed at 2 in the support test", "slfcl/eob/rd.py",
      "e - float(kappa) * _noise_energy(noise, U, V, ph[sl], pe[sl], mm)",
      "e - 2.0 * _noise_energy(noise, U, V, ph[sl], pe[sl], mm)",
      f"{T_RD}::test_noise_support_matches_its_definition"),
    M("rd.candidates: a kept coefficient worth e - N, not e - 2N", "slfcl/eob/rd.py",
      "e = rel[sl].astype(np.float64) - 2.0 * (share / mm)[:, None]",
      "e = rel[sl].astype(np.float64) - 1.0 * (share / mm)[:, None]",
      f"{T_RD}::test_noise_support_matches_its_definition"),
    M("rd.prune_step: an exemplar kept when it saves just its price", "slfcl/eob/rd.py",
      "net = np.asarray(saving, np.float64) - np.asarray(price, np.float64)",
      "net = np.asarray(saving, np.float64) - 0.5 * np.asarray(price, np.float64)",
      f"{T_RD}::test_prune_removes_exemplars_that_do_not_pay"),
    M("noise.estimate: the quantile counted from the large end", "slfcl/noise.py",
      "k = min(mm - 1, int(round((1.0 - QUANTILE) * (mm - 1))))", "k = min(mm - 1, int(round(QUANTILE * (mm - 1))))",
      "tests/test_noise_aware.py::test_estimate_is_near_the_true_noise_and_small_on_clean_data"),
    M("noise.from_variance: one channel only", "slfcl/noise.py",
      "return np.sum(np.asarray(variance, np.float64), axis=(1, 2, 3))",
      "return np.sum(np.asarray(variance, np.float64)[..., 0], axis=(1, 2))",
      "tests/test_noise_aware.py::test_from_variance_sums_each_hrdf"),
    M("transfer.variance: the slope not squared", "slfcl/transfer.py",
      "return var * (gamma * (np.asarray(H, np.float64) + offset) ** (gamma - 1.0)) ** 2",
      "return var * (gamma * (np.asarray(H, np.float64) + offset) ** (gamma - 1.0))",
      "tests/test_transfer.py::test_forward_inverse_round_trip_and_slope"),
    M("transfer.inverse: the offset's power left out", "slfcl/transfer.py",
      "(np.maximum(y, 0.0) + offset ** gamma) ** (1.0 / gamma) - offset", "(np.maximum(y, 0.0) + offset) ** (1.0 / gamma) - offset",
      "tests/test_transfer.py::test_forward_inverse_round_trip_and_slope"),
    M("transfer.offset_for: the offset not scaled by the mean", "slfcl/transfer.py",
      "return OFFSET_REL * m if m > 0", "return OFFSET_REL if m > 0",
      "tests/test_transfer.py::test_a_scaled_light_field_codes_the_same"),
    M("quant.quantise: the per-HRDF bound checked at 4x the budget", "slfcl/eob/quant.py",
      "todo = todo & (noise > noise2) & (e > e_min)", "todo = todo & (noise > 4 * noise2) & (e > e_min)",
      "tests/test_noise_aware.py::test_residual_matches_the_stored_noise_energy_per_hrdf", f"{T_RD}::test_size_falls_monotonically_with_the_rate_knob"),
    M("quant.basis_exponent: m1 * m2 rows, not m1 + m2", "slfcl/eob/quant.py",
      "delta = np.sqrt(12.0 * rel2 / (m1 + m2))", "delta = np.sqrt(12.0 * rel2 / (m1 * m2))",
      f"{T_RD}::test_quantised_bases_round_trip_within_the_step"),
    M("format.pack_map: the texel's bit in LSB-first order", "slfcl/eob/format.py",
      "(np.asarray(idx, np.int64), r >> 3), (128 >> (r & 7)).astype(np.uint8))",
      "(np.asarray(idx, np.int64), r >> 3), (1 << (r & 7)).astype(np.uint8))",
      "tests/test_coefficients.py::test_pack_round_trips_exactly"),
    M("format.undelta_runs: a run's start value dropped", "slfcl/eob/format.py",
      "return (cs - cs[..., start] + d[..., start]).astype(np.int16)", "return (cs - cs[..., start]).astype(np.int16)",
      "tests/test_coefficients.py::test_pack_round_trips_exactly"),
    M("denoise: invalid texels filled from the wrong neighbour", "slfcl/denoise.py",
      "return idx[near[0], near[1]], on", "return idx[near[1] % idx.shape[0], near[0] % idx.shape[1]], on",
      "tests/test_denoise.py::test_fill_indices_point_at_the_nearest_valid_texel"),
]


def _tree_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                         capture_output=True, check=True).stdout.decode()
    return [f for f in out.split("\0") if f and (ROOT / f).is_file()]


def _copy_tree(dst: Path):
    for f in _tree_files():
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dst / f)


def _run_tests(copy: Path, tests, timeout) -> tuple[int, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(copy) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("POCL_CACHE_DIR", str(ROOT / ".pocl-cache"))      # PoCL keys on the source: a mutated kernel rebuilds
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "--no-header", *tests]
    try:
        p = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return -1, f"timed out after {timeout} s"
    lines = (p.stdout + p.stderr).splitlines()
    failed = next((ln for ln in lines if ln.startswith(("FAILED", "ERROR"))), None)
    why = next((ln for ln in lines if ln.startswith("E ")), None)
    first = " | ".join(ln.strip()[:240] for ln in (failed, why) if ln) or (lines[-1] if lines else "")
    return p.returncode, first


def _check(copy: Path, m) -> str:
    text = (copy / m["file"]).read_text()
    n = text.count(m["old"])
    if n != 1:
        raise SystemExit(f"mutate: {m['name']!r}: its old text occurs {n} times in {m['file']} (the list is stale)")
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--list", action="store_true", help="print the mutations and their tests, run nothing")
    ap.add_argument("--only", nargs="*", default=None, metavar="TEXT", help="mutations whose name contains TEXT")
    ap.add_argument("--no-baseline", action="store_true", help="skip running the named tests on the unchanged tree")
    ap.add_argument("--timeout", type=float, default=900, help="seconds per pytest run (a timeout counts as caught)")
    a = ap.parse_args(argv)
    muts = [m for m in MUTATIONS if a.only is None or any(s in m["name"] for s in a.only)]
    if a.list:
        for i, m in enumerate(muts, 1):
            print(f"{i:2d}. {m['name']} ({m['file']}): {' '.join(m['tests'])}")
        return 0
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="slfcl-mutate-") as tmp:
        copy = Path(tmp)
        _copy_tree(copy)
        for m in muts:
            _check(copy, m)
        if not a.no_baseline:
            tests = sorted({t for m in muts for t in m["tests"]})
            t = time.perf_counter()
            rc, first = _run_tests(copy, tests, a.timeout * 2)
            print(f"baseline: {len(tests)} tests on the unchanged tree: {'pass' if rc == 0 else 'FAIL'} "
                  f"({time.perf_counter() - t:.0f} s){'' if rc == 0 else ': ' + first}", flush=True)
            if rc != 0:
                return 1
        caught = missed = 0
        for i, m in enumerate(muts, 1):
            path = copy / m["file"]
            original = path.read_bytes()
            text = _check(copy, m)
            path.write_text(text.replace(m["old"], m["new"]))
            t = time.perf_counter()
            try:
                rc, first = _run_tests(copy, m["tests"], a.timeout)
            finally:
                path.write_bytes(original)
            ok = rc != 0
            caught += ok
            missed += not ok
            print(f"{i:2d}. {'caught' if ok else 'MISSED'} ({time.perf_counter() - t:.0f} s) {m['name']}\n"
                  f"    ran: {' '.join(m['tests'])}\n    {first if ok else 'all passed'}", flush=True)
    print(f"mutations: {len(muts)}, caught {caught}, missed {missed} ({time.perf_counter() - t_all:.0f} s)")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
