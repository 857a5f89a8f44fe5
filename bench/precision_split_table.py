#!/usr/bin/env python3
"""The table of docs/parity.md, "Precision split, layer by layer", from the
JSON lines of bench/precision_crops.py (one or more runs, any tiers).

    python bench/precision_split_table.py FILE.jsonl ... [--prescreen PRESCREEN.jsonl]

One row per precision and tier: the percentage of pixels within 0.01 px of the
original's float32 output on case-a, case-b and every stable crop (a crop
whose original float32 and float64 outputs agree on every pixel), the largest
difference in px where some pixel is off, and whether the row passes issue
42's bar (100 % on both cases, >= 99.9 % on every stable crop). The optional
pre-screen file (bench/precision_prescreen.py) fills the last column: the
relative L2 error of fnet against the original's float32 dump of case-a."""
import argparse
import json

CASES = ("case-a", "case-b")
CROP_BAR = 0.999


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+")
    p.add_argument("--prescreen")
    a = p.parse_args()
    rows = [json.loads(line) for f in a.files for line in open(f) if line.strip()]
    prescreen = {}
    if a.prescreen:
        for line in open(a.prescreen):
            r = json.loads(line)
            prescreen[(r["precision"], r["isa"])] = f"{r['fnet_rel_l2']:.3e}"
    inputs = [i for i in ordered({r["input"] for r in rows}, rows) if is_judged(i, rows)]
    results = {}  # (precision, isa) -> {input: agreement}
    for r in rows:
        for key, value in r.items():
            if isinstance(value, dict) and "within" in value and "_vs_" not in key and key != "original_f32_vs_f64":
                results.setdefault((key, r["isa"]), {})[r["input"]] = value
    print("| f64 layers (precision) | tier | " + " | ".join(inputs) + " | passes | fnet rel L2 |")
    print("|---" * (len(inputs) + 4) + "|")
    for (precision, isa), got in results.items():
        cells = [cell(got.get(i)) for i in inputs]
        verdict = passes(got, inputs)
        screen = prescreen.get((precision, isa), "")
        print(f"| {precision} | {isa} | " + " | ".join(cells) + f" | {verdict} | {screen} |")


def ordered(names, rows):
    """Cases first, then the crops in the order they were measured."""
    seen = []
    for r in rows:
        if r["input"] not in seen:
            seen.append(r["input"])
    return sorted(names, key=lambda n: (n not in CASES, seen.index(n)))


def is_judged(name, rows):
    """Cases always; a crop when the original's two precisions agree on it."""
    if name in CASES:
        return True
    return all(r["original_f32_vs_f64"]["within"] == 1.0 for r in rows if r["input"] == name)


def cell(agreement):
    if agreement is None:
        return "-"
    if agreement["within"] == 1.0:
        return "100"
    return f"**{100 * agreement['within']:.2f}** ({agreement['max']:.2g})"


def passes(got, inputs):
    if any(i not in got for i in inputs):
        return "incomplete"
    ok = all(got[c]["within"] == 1.0 for c in CASES if c in inputs) and all(
        got[i]["within"] >= CROP_BAR for i in inputs if i not in CASES)
    return "yes" if ok else "no"


if __name__ == "__main__":
    main()
