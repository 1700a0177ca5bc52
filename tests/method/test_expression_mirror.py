"""The browser app checks a signal expression as it is typed (frontend/src/expression.ts): it must
say exactly what the service's parser says (problem, column, span) and accept what it accepts.
Compiled with the app's own TypeScript and run by node; skipped without them."""

from __future__ import annotations

import json
import random
import shutil
import subprocess
from pathlib import Path

import pytest

from changecal.method.expression import ExpressionError, parse_expression
from tests.method.test_expression import BAD, GOOD

FRONTEND = Path(__file__).resolve().parents[2] / "frontend"
TSC = FRONTEND / "node_modules" / ".bin" / "tsc"


def _python(text: str) -> dict:
    try:
        return {"channels": list(parse_expression(text).channels)}
    except ExpressionError as e:
        return {"problem": e.problem, "column": e.column, "length": e.length}


@pytest.fixture(scope="module")
def browser_check(tmp_path_factory):
    node = shutil.which("node")
    if node is None or not TSC.exists():
        pytest.skip("node or the frontend's TypeScript (npm ci in frontend/) is missing")
    out = tmp_path_factory.mktemp("expression-js")
    subprocess.run([str(TSC), str(FRONTEND / "src" / "expression.ts"), "--outDir", str(out),
                    "--target", "es2022", "--module", "es2022", "--skipLibCheck"],
                   check=True, capture_output=True, timeout=120)
    (out / "package.json").write_text('{"type": "module"}')
    runner = out / "run.js"
    runner.write_text(
        'import { checkExpression } from "./expression.js";\n'
        'import { readFileSync } from "node:fs";\n'
        'const texts = JSON.parse(readFileSync(0, "utf8"));\n'
        'process.stdout.write(JSON.stringify(texts.map((t) => checkExpression(t))));\n')

    def check(texts: list[str]) -> list[dict]:
        done = subprocess.run([node, str(runner)], input=json.dumps(texts), text=True,
                              capture_output=True, check=True, timeout=60)
        return json.loads(done.stdout)

    return check


def test_the_same_answers_for_the_tables(browser_check):
    texts = [t for t, *_ in BAD] + [t for t, *_ in GOOD] + ["2 x force", "abs(force)", "force"]
    for text, js in zip(texts, browser_check(texts), strict=True):
        assert js == _python(text), text


def test_the_same_answers_for_random_text(browser_check):
    rng = random.Random(13)
    alphabet = "ab1 .+-*/()e_x\t^"
    texts = ["".join(rng.choice(alphabet) for _ in range(rng.randint(0, 14)))
             for _ in range(400)]
    for text, js in zip(texts, browser_check(texts), strict=True):
        assert js == _python(text), text
