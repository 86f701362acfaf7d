#!/usr/bin/env python3
"""Size rules for the product and lab sources: no file over 700 lines, no function over 120.

Counted: every `.rs` file under `crates/`, except generated code (files whose first lines say
`@generated`) and test code (a file's trailing `#[cfg(test)]` module and `tests/`, `benches/`,
`fuzz/`, which live outside `crates/`). A function's length runs from its `fn` line to its
closing brace. Exit status 1 and one line per breach when a rule is broken.

Usage: scripts/check-sizes.py [ROOT]   (ROOT defaults to the repository holding this script)
"""

import pathlib
import re
import sys

MAX_FILE = 700
MAX_FN = 120
FN = re.compile(r"^\s*(pub(\([^)]*\))?\s+)?((const|async|unsafe|extern\s+\"[^\"]*\")\s+)*fn\s+(\w+)")


def strip(line, in_block):
    """The line without string/char literals and comments; whether a block comment is open."""
    out = []
    i = 0
    n = len(line)
    while i < n:
        if in_block:
            end = line.find("*/", i)
            if end < 0:
                return "".join(out), True
            i = end + 2
            in_block = False
            continue
        c = line[i]
        if line.startswith("//", i):
            break
        if line.startswith("/*", i):
            in_block = True
            i += 2
            continue
        if c == '"':
            i += 1
            while i < n and line[i] != '"':
                i += 2 if line[i] == "\\" else 1
            i += 1
            continue
        if c == "'" and i + 2 < n and (line[i + 2] == "'" or line[i + 1] == "\\"):
            # a char literal ('x' or '\n'); lifetimes ('a) pass through
            end = line.find("'", i + 2 if line[i + 1] == "\\" else i + 1)
            i = (end + 1) if end > 0 else n
            continue
        out.append(c)
        i += 1
    return "".join(out), in_block


def code_lines(text):
    """The file's lines up to its trailing `#[cfg(test)]` module."""
    lines = text.splitlines()
    for k, line in enumerate(lines):
        if line.startswith("#[cfg(test)]") and any(
            l.startswith(("mod ", "pub(crate) mod ")) for l in lines[k + 1 : k + 3]
        ):
            return lines[:k]
    return lines


def functions(lines):
    """(name, first line, length) of every function with a body."""
    found = []
    in_block = False
    stack = []  # (name, start, depth at which its body opened) for functions awaiting their `{`
    open_fns = []  # (name, start, depth of its body)
    depth = 0
    nest = 0  # ( and [ open: a `;` inside them (`[f64; 2]`) ends no declaration
    for k, raw in enumerate(lines):
        code, in_block = strip(raw, in_block)
        m = FN.match(code)
        if m:
            stack.append((m.group(5), k))
        for c in code:
            if c in "([":
                nest += 1
            elif c in ")]":
                nest = max(0, nest - 1)
            if c == "{":
                depth += 1
                if stack:
                    name, start = stack.pop()
                    open_fns.append((name, start, depth))
            elif c == "}":
                if open_fns and open_fns[-1][2] == depth:
                    name, start, _ = open_fns.pop()
                    found.append((name, start + 1, k - start + 1))
                depth -= 1
            elif c == ";" and nest == 0 and stack and depth == (open_fns[-1][2] if open_fns else depth):
                stack.pop()  # a declaration without a body (trait method, extern fn)
    return found


def main():
    root = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else pathlib.Path(__file__).parent.parent)
    breaches = []
    files = sorted((root / "crates").rglob("*.rs"))
    if not files:
        print(f"check-sizes: no .rs files under {root / 'crates'}", file=sys.stderr)
        return 2
    for path in files:
        text = path.read_text()
        if "@generated" in "\n".join(text.splitlines()[:5]):
            continue
        lines = code_lines(text)
        rel = path.relative_to(root)
        if len(lines) > MAX_FILE:
            breaches.append(f"{rel}: {len(lines)} lines (at most {MAX_FILE}, its tests aside)")
        for name, start, length in functions(lines):
            if length > MAX_FN:
                breaches.append(f"{rel}:{start}: fn {name} is {length} lines (at most {MAX_FN})")
    for b in breaches:
        print(b)
    print(f"check-sizes: {len(files)} files, {len(breaches)} breaches", file=sys.stderr)
    return 1 if breaches else 0


if __name__ == "__main__":
    sys.exit(main())
