"""The C helpers of generated code (`export.c_codegen.HELPERS_FILE`, package data): the file
compiles on its own, every helper defines the function it is named after, and each one lists
the other helpers it calls, so that a unit which copies one gets everything it needs."""

from __future__ import annotations

import importlib.resources
import re
import subprocess

from hexapod_mjx.export import c_codegen
from hexapod_mjx.runtime.native_tick import compiler


def test_helpers_file_compiles_on_its_own(tmp_path):
    source = importlib.resources.files("hexapod_mjx.export").joinpath(c_codegen.HELPERS_FILE)
    path = tmp_path / c_codegen.HELPERS_FILE
    path.write_text(source.read_text(encoding="utf-8"), encoding="utf-8")
    command = [*compiler(), "-std=c99", "-Wall", "-Wextra", "-Werror", "-Wno-unused-function"]
    done = subprocess.run(
        [*command, "-c", "-o", str(tmp_path / "helpers.o"), str(path)], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr


def test_each_helper_defines_its_function_and_lists_what_it_calls():
    includes, helpers, needs = c_codegen.read_helpers()
    assert includes.splitlines() == [
        f"#include <{h}.h>" for h in ("float", "math", "stdbool", "stdint", "string")
    ]
    assert {"hx_max", "hx_lu", "hx_trsv", "hx_trsm", "hx_qr"} <= set(helpers)
    for name, body in helpers.items():
        assert re.search(rf"^static (inline )?\w+ {name}\(", body, re.MULTILINE), name
        called = {other for other in helpers if other != name and re.search(rf"\b{other}\(", body)}
        assert called == set(needs[name]), name


def test_a_unit_gets_a_helper_with_the_helpers_it_needs():
    unit = c_codegen.Unit()
    unit.helper("hx_trsm")
    source = unit.source("/* test */", "")
    assert source.index("hx_trsv(const double") < source.index("hx_trsm(const double")
    assert "hx_lu" not in source
