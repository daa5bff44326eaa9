#!/usr/bin/env python3
"""check-docs.py: keeps the documents true. Exits non-zero, naming each fault, if
- a relative link in a committed Markdown file names a file that does not exist, or an
  anchor (`#name`) that the target file does not define (a heading's GitHub slug or an
  explicit `<a id="name">`);
- a command in a README's code block or inline code names a committed-looking path
  (`experiments/…`, `models/…`, `python/…`, `data/…`, `*.toml`) that does not exist;
- the README's results table differs from `experiments/results/paper-grid/table.md`.
Standard library only; run from anywhere: `python3 .ci/check-docs.py`."""
import os
import re
import subprocess
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
os.chdir(ROOT)

LINK = re.compile(r"\[(?:[^\]\[]|\[[^\]]*\])*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
ANCHOR = re.compile(r"<a\s+(?:id|name)=\"([^\"]+)\"")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
FENCE = re.compile(r"^\s*(```|~~~)")


def markdown_files():
    out = subprocess.run(["git", "ls-files", "*.md"], capture_output=True, text=True,
                         check=True).stdout.split()
    # A file written but not yet committed is checked too.
    extra = subprocess.run(["git", "ls-files", "--others", "--exclude-standard", "*.md"],
                           capture_output=True, text=True, check=True).stdout.split()
    return sorted(set(out + extra))


def slug(text):
    """GitHub's heading anchor: lower case, markup and punctuation dropped, spaces to '-'."""
    text = re.sub(r"<[^>]+>", "", text)
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    text = text.replace("`", "").replace("*", "").replace("\\", "")
    text = text.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


_anchors = {}


def anchors(path):
    if path not in _anchors:
        found, seen = set(), {}
        in_fence = False
        with open(path, encoding="utf-8") as f:
            for line in f:
                if FENCE.match(line):
                    in_fence = not in_fence
                    continue
                found.update(ANCHOR.findall(line))
                m = HEADING.match(line)
                if m and not in_fence:
                    s = slug(m[2])
                    n = seen.get(s, 0)
                    seen[s] = n + 1
                    found.add(s if n == 0 else f"{s}-{n}")
        _anchors[path] = found
    return _anchors[path]


def strip_code(text):
    """The text with fenced blocks and inline code blanked, so links inside code don't count."""
    out, in_fence = [], False
    for line in text.splitlines():
        if FENCE.match(line):
            in_fence = not in_fence
            out.append("")
            continue
        out.append("" if in_fence else re.sub(r"`[^`]*`", "``", line))
    return "\n".join(out)


def check_links(files):
    faults = []
    for md in files:
        text = strip_code(open(md, encoding="utf-8").read())
        for lineno, line in enumerate(text.splitlines(), 1):
            for target in LINK.findall(line):
                if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("//"):
                    continue  # absolute URL, mailto:
                path, _, frag = target.partition("#")
                resolved = md if not path else os.path.normpath(
                    os.path.join(os.path.dirname(md), path))
                if not os.path.exists(resolved):
                    faults.append(f"{md}:{lineno}: link to {target}: {resolved} does not exist")
                    continue
                if frag:
                    if os.path.isdir(resolved):
                        resolved = os.path.join(resolved, "README.md")
                    if not resolved.endswith(".md") or not os.path.exists(resolved):
                        continue
                    if frag not in anchors(resolved):
                        faults.append(f"{md}:{lineno}: link to {target}: no anchor "
                                      f"#{frag} in {resolved}")
    return faults


# Paths a command names: committed project paths, and config files.
PATH = re.compile(r"(?<![\w./-])((?:experiments|models|python|data|\.ci)/[\w./+-]*[\w/]"
                  r"|[\w-]+\.toml)(?![\w/-])")


def command_spans(text):
    """Code a README shows as a command: fenced blocks and inline code."""
    in_fence, block = False, []
    for line in text.splitlines():
        if FENCE.match(line):
            if in_fence:
                yield "\n".join(block)
                block = []
            in_fence = not in_fence
            continue
        if in_fence:
            block.append(line)
        else:
            yield from re.findall(r"`([^`]+)`", line)


def check_commands(files):
    faults = []
    for md in files:
        if os.path.basename(md) != "README.md":
            continue
        base = os.path.dirname(md)
        for span in command_spans(open(md, encoding="utf-8").read()):
            if not re.search(r"(^|[\s/])(cargo|train|eval|grid|bench|ddp|demo|plot|python3?|"
                             r"pytest|pip|tensorboard)\s", span):
                continue
            for p in PATH.findall(span):
                if any(c in p for c in "<>*{}") or "CELL" in p or "CKPT" in p:
                    continue
                p = p.rstrip("/.")
                candidates = [p, os.path.join(base, p)]
                if p.endswith(".toml") and "/" not in p:
                    candidates += [os.path.join(d, p) for d in
                                   ("experiments", "experiments/grids", "experiments/ablations")]
                # Paths a command writes (runs/…, --out, --render) are outputs, not inputs.
                if re.search(r"(--out|--render|--save|-o)\s+\S*" + re.escape(p), span):
                    continue
                if not any(os.path.exists(c) for c in candidates):
                    faults.append(f"{md}: command `{span.strip()[:80]}` names {p}, "
                                  "which does not exist")
    return faults


def table_rows(text):
    return [line.strip() for line in text.splitlines() if line.strip().startswith("|")]


NETWORK = re.compile(r"(shallow|deep|rnn|recurrent)(\d+)(-relu)?$")


def check_results_table():
    """The README's table is paper-grid/table.md's 10-terrain rows, its columns network,
    units, train, validation, test and θ⁰."""
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in
            table_rows(open("experiments/results/paper-grid/table.md", encoding="utf-8").read())]
    head, body = rows[0], rows[2:]
    col = {name: head.index(name) for name in ("network", "units", "training terrains",
           "train success", "validation success", "test success", "θ⁰ validation / test")}
    expected = []
    for r in body:
        if r[col["training terrains"]] != "10":
            continue
        m = NETWORK.match(r[col["network"]])
        kind = {"shallow": "shallow", "deep": "deep", "rnn": "recurrent", "recurrent": "recurrent"}[m[1]] if m else None
        name = f"{kind} {m[2]}" if m else r[col["network"]]
        units = {"relu": "ReLU"}.get(r[col["units"]], r[col["units"]])
        expected.append("| " + " | ".join([name, units, r[col["train success"]],
                                           r[col["validation success"]], r[col["test success"]],
                                           r[col["θ⁰ validation / test"]]]) + " |")
    readme = [line.strip() for line in open("README.md", encoding="utf-8")]
    header = "| network | units | train | validation | test | θ⁰ validation / test |"
    if header not in readme:
        return [f"README.md: the results table (header {header!r}) is missing"]
    start = readme.index(header) + 2
    shown = []
    for line in readme[start:]:
        if not line.startswith("|"):
            break
        shown.append(line)
    if shown != expected:
        diff = next((f"row {i + 1}: README {a!r}, table.md gives {b!r}"
                     for i, (a, b) in enumerate(zip(shown, expected)) if a != b),
                    f"{len(shown)} rows against {len(expected)}")
        return ["README.md: the results table differs from the 10-terrain rows of "
                f"experiments/results/paper-grid/table.md ({diff})"]
    return []


def main():
    files = markdown_files()
    faults = check_links(files) + check_commands(files) + check_results_table()
    for fault in faults:
        print(fault, file=sys.stderr)
    print(f"check-docs: {len(files)} Markdown files, {len(faults)} faults")
    return 1 if faults else 0


if __name__ == "__main__":
    sys.exit(main())
