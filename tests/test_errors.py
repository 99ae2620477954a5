"""The error tree decides exit codes and retries (errors.py); nothing sets them on an instance."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from gcs_planner import errors
from gcs_planner.cli import main
from gcs_planner.manifest import ManifestError
from gcs_planner.mavlink.protocol import MissionTransferError, ReadbackMismatch

from .conftest import ROOT


@pytest.mark.parametrize("cls, code", [
    (errors.UsageError, 2), (errors.ScenarioError, 2), (errors.MissionFormatError, 2), (errors.KeyFileError, 2),
    (ManifestError, 2), (errors.InfeasibleError, 3), (errors.VerificationError, 3), (errors.LinkError, 4),
    (MissionTransferError, 4), (errors.GcsPlannerError, 1)])
def test_the_class_decides_the_exit_code(cls, code):
    assert cls("x").exit_code == code


def test_no_module_sets_an_exit_code_on_an_instance():
    offenders = []
    for p in (ROOT / "gcs_planner").rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.Assign, ast.AugAssign)):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                for t in targets:
                    if isinstance(t, ast.Attribute) and t.attr in ("exit_code", "retryable") \
                            and not (isinstance(t.value, ast.Name) and t.value.id == "self"):
                        offenders.append(f"{p.relative_to(ROOT)}:{node.lineno}")
    assert offenders == []


def test_retries_are_decided_by_the_error():
    assert not MissionTransferError("refused", 6, refused=True).retryable        # INVALID_PARAM1: final
    assert MissionTransferError("cancelled", 15, refused=True).retryable         # OPERATION_CANCELLED
    assert MissionTransferError("no answer").retryable                           # a timeout
    assert ReadbackMismatch("read-back differs").retryable
    assert isinstance(ReadbackMismatch("x"), errors.LinkError)


def test_a_bad_option_is_a_usage_error(capsys):
    assert main(["plan", str(ROOT / "missions" / "fig6.geojson"), "--out", "/tmp/never", "--tracking-margin", "-1",
                 "--json"]) == 2
    err = json.loads(capsys.readouterr().out)["error"]
    assert err["kind"] == "UsageError" and "--tracking-margin" in err["message"]
    assert not Path("/tmp/never").exists()


def test_a_bad_key_file_is_invalid_input(tmp_path, capsys):
    k = tmp_path / "k"
    k.write_text("abcd")
    assert main(["download", "--link", "udpout:127.0.0.1:9", "--out", str(tmp_path / "m.plan"), "--signing-key",
                 str(k), "--json"]) == 2
    assert json.loads(capsys.readouterr().out)["error"]["kind"] == "KeyFileError"
