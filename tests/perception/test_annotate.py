"""The annotate pipeline end to end against loopback servers: lab and grocery, failures, resume, replay, CLI."""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tests.perception.vlm.fake_servers import (
    GEMINI_KEY,
    Recorded,
    Reply,
    ScriptedServer,
    gemini_body,
    gemini_error,
    openai_body,
)
from tests.perception.walk import (
    LAB_ANSWER,
    N_FRAMES,
    SHELF_BOXES,
    client_for,
    depth_mm,
    frames_of,
    make_dataset,
    read_lines,
)
from vlmgloc.cli import main
from vlmgloc.data import Dataset
from vlmgloc.data.depth import box_depth, load_depth_image
from vlmgloc.perception.annotate import AnnotateOptions, annotate_sequence
from vlmgloc.perception.cache import VlmCache
from vlmgloc.perception.detector import BoxesFromFile
from vlmgloc.perception.vlm.base import PermanentVlmError
from vlmgloc.perception.vlm.client import VlmClient
from vlmgloc.perception.vlm.gemini import GeminiBackend
from vlmgloc.perception.vlm.prompts import REASK_SUFFIX
from vlmgloc.perception.vlm.replay import ReplayBackend
from vlmgloc.perception.vlm.retry import Retrier, RetryPolicy


def prompt_of(record: Recorded) -> str:
    return record.body["contents"][0]["parts"][-1]["text"]


def test_lab_frames_annotated_with_depth_and_written_atomically(tmp_path, gemini_key):
    root = make_dataset(tmp_path / "ds")
    before = read_lines(root)
    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER))]) as server:
        client = client_for(server.url, tmp_path / "cache.sqlite")
        report = annotate_sequence(
            Dataset.open(root), "walk", client=client, options=AnnotateOptions(max_concurrency=3)
        )
        hits = server.hits
    assert hits == N_FRAMES and (report.ok, report.failed, report.frames) == (N_FRAMES, 0, N_FRAMES)
    for i, frame in enumerate(frames_of(root)):
        chair, cabinet = sorted(frame["annotation"]["objects"], key=lambda o: o["label"])
        assert cabinet["label"] == "yellow flammables cabinet" and cabinet["perm"] == "S"
        assert cabinet["depth_m"] == pytest.approx(1.0 + 0.1 * i)
        assert chair["depth_m"] == pytest.approx(3.0)
        assert frame["vlm"]["status"] == "ok" and frame["vlm"]["model"] == "gemini-3-flash-preview"
        assert frame["vlm"]["cached"] is False
    assert read_lines(root)[-1] == before[-1] == "{this line is broken"
    assert not list((root / "sequences" / "walk").glob("*.bak"))
    assert client.stats.input_tokens == N_FRAMES * 1200


def test_unparsable_answer_is_reasked_once_then_failed_with_raw_text(tmp_path, gemini_key):
    root = make_dataset(tmp_path / "ds")

    def script(record: Recorded, index: int) -> Reply:
        if prompt_of(record).endswith(REASK_SUFFIX) and index % 4 != 3:
            return Reply(200, gemini_body(LAB_ANSWER))
        return Reply(200, gemini_body("Sorry, I see a lab with some objects."))

    with ScriptedServer(script) as server:
        report = annotate_sequence(
            Dataset.open(root),
            "walk",
            client=client_for(server.url, tmp_path / "c.sqlite"),
            options=AnnotateOptions(max_concurrency=1),
        )
        hits = server.hits
    assert hits == 2 * N_FRAMES and report.reasked == N_FRAMES
    frames = frames_of(root)
    failed = [f for f in frames if f["vlm"]["status"] == "failed"]
    assert report.failed == len(failed) >= 1 and report.ok == N_FRAMES - len(failed)
    for frame in failed:
        assert "annotation" not in frame
        assert frame["vlm"]["raw_text"] == "Sorry, I see a lab with some objects."
        assert frame["vlm"]["reasked"] is True
    assert all(len(f["annotation"]["objects"]) == 2 for f in frames if f["vlm"]["status"] == "ok")


def test_transient_failures_never_stop_the_run_and_are_not_cached(tmp_path, gemini_key):
    root = make_dataset(tmp_path / "ds")
    with ScriptedServer([Reply(503, gemini_error(503, "UNAVAILABLE", "overloaded"))]) as server:
        report = annotate_sequence(
            Dataset.open(root), "walk", client=client_for(server.url, tmp_path / "c.sqlite", attempts=2)
        )
        assert server.hits == 2 * N_FRAMES
    assert report.failed == N_FRAMES
    assert {f["vlm"]["failure"] for f in frames_of(root)} == {"transient"}
    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER))]) as server:
        report = annotate_sequence(Dataset.open(root), "walk", client=client_for(server.url, tmp_path / "c.sqlite"))
        assert server.hits == N_FRAMES
    assert report.ok == N_FRAMES


def test_killed_run_resumes_without_repeating_a_request(tmp_path, gemini_key):
    root = make_dataset(tmp_path / "ds")
    original = read_lines(root)
    done = []

    def kill_after_three(outcome) -> None:
        done.append(outcome)
        if len(done) == 3:
            raise KeyboardInterrupt

    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER))]) as server:
        with pytest.raises(KeyboardInterrupt):
            annotate_sequence(
                Dataset.open(root),
                "walk",
                client=client_for(server.url, tmp_path / "c.sqlite"),
                options=AnnotateOptions(max_concurrency=1),
                on_frame=kill_after_three,
            )
        first_hits = server.hits
    assert first_hits == 3 and read_lines(root) == original
    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER))]) as server:
        client = client_for(server.url, tmp_path / "c.sqlite")
        report = annotate_sequence(Dataset.open(root), "walk", client=client)
        second_hits = server.hits
    assert second_hits == N_FRAMES - 3 and client.stats.cache_hits == 3
    assert report.ok == N_FRAMES
    assert sorted(f["vlm"]["cached"] for f in frames_of(root)) == [False] * 3 + [True] * 3


def test_rejected_key_stops_the_run_and_the_key_never_leaks(tmp_path, gemini_key, caplog):
    caplog.set_level(logging.DEBUG)
    root = make_dataset(tmp_path / "ds")
    original = read_lines(root)
    with ScriptedServer([Reply(403, gemini_error(403, "PERMISSION_DENIED", f"key {gemini_key} rejected"))]) as server:
        with pytest.raises(PermanentVlmError) as caught:
            annotate_sequence(Dataset.open(root), "walk", client=client_for(server.url, tmp_path / "c.sqlite"))
    assert read_lines(root) == original
    assert gemini_key not in str(caught.value)
    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER))]) as server:
        annotate_sequence(Dataset.open(root), "walk", client=client_for(server.url, tmp_path / "c.sqlite"))
    for path in [tmp_path / "c.sqlite", *tmp_path.glob("c.sqlite*"), root / "sequences" / "walk" / "frames.jsonl"]:
        assert GEMINI_KEY.encode() not in path.read_bytes(), path
    assert gemini_key not in caplog.text


def grocery_script(record: Recorded, index: int) -> Reply:
    """Names every crop of the grid the prompt announces, plus one ID that is not in the grid."""
    n = int(re.search(r"a grid of (\d+) product images", prompt_of(record)).group(1))
    products = [
        {"id": f"C{k}", "product_name": f"Product {k}", "brand": "Laxmi", "category": "Lentils", "is_blurry": False}
        for k in range(n)
    ]
    products.append({"id": "C99", "product_name": "ghost", "brand": None, "category": None, "is_blurry": False})
    return Reply(200, gemini_body(json.dumps({"products": products, "suitable_for_localization": True})))


def test_grocery_crops_go_back_to_their_boxes(tmp_path, gemini_key):
    root = make_dataset(tmp_path / "ds", domain="grocery")
    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps({f"images/{i:04d}.png": SHELF_BOXES for i in range(N_FRAMES - 1)}))
    with ScriptedServer(grocery_script) as server:
        report = annotate_sequence(
            Dataset.open(root),
            "walk",
            client=client_for(server.url, tmp_path / "c.sqlite"),
            detector=BoxesFromFile(boxes),
            options=AnnotateOptions(max_crops_per_grid=2),
        )
        requests = list(server.requests)
    assert len(requests) == 2 * (N_FRAMES - 1), "two grids per frame, none for the frame without boxes"
    assert sorted(re.search(r"grid of (\d+)", prompt_of(r)).group(1) for r in requests) == ["1"] * 5 + ["2"] * 5
    frames = frames_of(root)
    for i, frame in enumerate(frames[:-1]):
        products = frame["annotation"]["products"]
        assert [p["id"] for p in products] == ["C0", "C1", "C2"]
        assert [p["box"] for p in products] == SHELF_BOXES
        assert [p["product_name"] for p in products] == ["Product 0", "Product 1", "Product 0"]
        assert products[0]["depth_m"] == pytest.approx(1.0 + 0.1 * i)
        assert products[2]["depth_m"] == pytest.approx(3.0)
        assert frame["annotation"]["suitable_for_localization"] is True
        assert frame["vlm"]["status"] == "partial" and frame["vlm"]["dropped"] == 2
    assert frames[-1]["annotation"] == {"products": [], "suitable_for_localization": False}
    assert report.partial == N_FRAMES - 1 and report.ok == 1


def test_grocery_needs_a_detector(tmp_path, gemini_key):
    root = make_dataset(tmp_path / "ds", domain="grocery")
    with pytest.raises(Exception, match="detector"):
        annotate_sequence(Dataset.open(root), "walk", client=client_for("http://127.0.0.1:9", tmp_path / "c.sqlite"))


@pytest.mark.parametrize("domain", ["lab", "grocery"])
def test_replay_runs_the_pipeline_offline(tmp_path, domain):
    root = make_dataset(tmp_path / "ds", domain=domain, stored=True)
    dataset = Dataset.open(root)
    report = annotate_sequence(dataset, "walk", replay=ReplayBackend(dataset))
    assert report.ok == N_FRAMES
    for i, frame in enumerate(frames_of(root)):
        if domain == "lab":
            (obj,) = frame["annotation"]["objects"]
            assert obj["label"] == f"poster {i}" and obj["depth_m"] == pytest.approx(1.0 + 0.1 * i)
        else:
            (product,) = frame["annotation"]["products"]
            assert product["product_name"] == f"tea {i}" and product["box"] == SHELF_BOXES[0]
            assert product["depth_m"] == pytest.approx(1.0 + 0.1 * i)
        assert frame["vlm"]["backend"] == "replay"


def test_replay_backend_generate_matches_by_image_bytes(tmp_path):
    root = make_dataset(tmp_path / "ds", stored=True)
    backend = ReplayBackend(Dataset.open(root))
    image = (root / "sequences" / "walk" / "images" / "0003.png").read_bytes()
    assert "poster 3" in backend.generate([image], "any prompt").text
    with pytest.raises(PermanentVlmError):
        backend.generate([Image.new("RGB", (5, 5))], "any prompt")


def test_depth_helpers(tmp_path):
    path = tmp_path / "d.png"
    Image.fromarray(depth_mm(2)).save(path)
    depth = load_depth_image(path, 0.001)
    assert box_depth(depth, (0, 0, 1000, 500)) == pytest.approx(1.2)
    assert box_depth(depth, (0, 0, 100, 1000)) is None
    np.save(tmp_path / "f.npy", np.full((4, 4), 2.5, dtype=np.float32))
    assert box_depth(load_depth_image(tmp_path / "f.npy", 0.001), (0, 0, 1000, 1000)) == 2.5
    Image.new("L", (4, 4)).save(tmp_path / "eight.png")
    with pytest.raises(Exception, match="16-bit"):
        load_depth_image(tmp_path / "eight.png", 0.001)


def test_cli_replay_and_gemini(tmp_path, gemini_key, monkeypatch):
    root = make_dataset(tmp_path / "ds", stored=True)
    assert main(["annotate", str(root), "--backend", "replay"]) == 0
    assert frames_of(root)[0]["vlm"]["backend"] == "replay"
    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER))]) as server:
        code = main(
            [
                "annotate",
                str(root),
                "--backend",
                "gemini",
                "--base-url",
                server.url,
                "--sequence",
                "walk",
                "--max-concurrency",
                "2",
                "--rpm",
                "6000",
            ]
        )
        assert code == 0 and server.hits == N_FRAMES
    assert (root / ".vlmgloc" / "vlm_cache.sqlite").is_file()
    assert all(len(f["annotation"]["objects"]) == 2 for f in frames_of(root))
    assert main(["annotate", str(root), "--backend", "gemini", "--sequence", "nope"]) == 1


def test_cli_openai_compatible_local_server(tmp_path, monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    root = make_dataset(tmp_path / "ds")
    with ScriptedServer([Reply(200, openai_body(LAB_ANSWER))]) as server:
        code = main(
            [
                "annotate",
                str(root),
                "--backend",
                "openai",
                "--model",
                "qwen2.5-vl",
                "--base-url",
                server.url + "/v1",
                "--cache",
                str(tmp_path / "c.sqlite"),
            ]
        )
        assert code == 0 and server.hits == N_FRAMES
    assert frames_of(root)[0]["vlm"]["model"] == "qwen2.5-vl"


# ------------------------------------------------------------------ never lose an annotation (issue 15)
def stored_annotations(root: Path) -> list[dict]:
    return [f["annotation"] for f in frames_of(root)]


@pytest.mark.parametrize(
    "reply",
    [
        "unreachable",
        Reply(500, gemini_error(500, "INTERNAL", "boom")),
        Reply(200, gemini_body("no JSON here at all")),
        Reply(200, gemini_body("[]")),
    ],
)
def test_a_failed_or_empty_answer_never_replaces_an_annotation_on_disk(tmp_path, gemini_key, dead_url, reply):
    root = make_dataset(tmp_path / "ds", stored=True)
    before = stored_annotations(root)
    if reply == "unreachable":
        report = annotate_sequence(Dataset.open(root), "walk", client=client_for(dead_url, tmp_path / "c.sqlite", 1))
    else:
        with ScriptedServer([reply]) as server:
            report = annotate_sequence(
                Dataset.open(root), "walk", client=client_for(server.url, tmp_path / "c.sqlite", 1)
            )
    assert stored_annotations(root) == before
    attempts = [f["vlm_last_attempt"] for f in frames_of(root)]
    assert {a["status"] for a in attempts} == (
        {"empty"} if reply != "unreachable" and reply.body == gemini_body("[]") else {"failed"}
    )
    assert report.failed == (0 if attempts[0]["status"] == "empty" else N_FRAMES)
    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER))]) as server:  # a later good answer replaces it
        annotate_sequence(Dataset.open(root), "walk", client=client_for(server.url, tmp_path / "c2.sqlite"))
    assert all(len(a["objects"]) == 2 for a in stored_annotations(root))
    assert not any("vlm_last_attempt" in f for f in frames_of(root))


def test_cli_exits_non_zero_with_a_count_when_frames_fail(tmp_path, monkeypatch, dead_url, capsys):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    root = make_dataset(tmp_path / "ds", stored=True)
    before = stored_annotations(root)
    code = main(
        [
            "annotate",
            str(root),
            "--sequence",
            "walk",
            "--backend",
            "openai",
            "--base-url",
            dead_url + "/v1",
            "--model",
            "m",
            "--max-attempts",
            "1",
            "--cache",
            str(tmp_path / "c.sqlite"),
        ]
    )
    assert code == 1
    assert f"{N_FRAMES} of {N_FRAMES} frames failed" in capsys.readouterr().err
    assert stored_annotations(root) == before


def test_nan_scan_ranges_are_written_as_null_and_no_temp_file_is_left(tmp_path, gemini_key):
    root = make_dataset(tmp_path / "ds")
    path = root / "sequences" / "walk" / "frames.jsonl"
    lines = path.read_text().splitlines()
    first = json.loads(lines[0])
    first["scan"] = {"angle_min": -1.0, "angle_increment": 1.0, "range_max": 10.0, "ranges": [1.0, None, 2.0]}
    lines[0] = json.dumps(first).replace('"ranges": [1.0, null, 2.0]', '"ranges": [1.0, NaN, 2.0]')
    assert "NaN" in lines[0]
    path.write_text("\n".join(lines) + "\n")
    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER))]) as server:
        report = annotate_sequence(Dataset.open(root), "walk", client=client_for(server.url, tmp_path / "c.sqlite"))
    assert report.ok == N_FRAMES
    written = path.read_text().splitlines()[0]
    assert "NaN" not in written and json.loads(written)["scan"]["ranges"] == [1.0, None, 2.0]
    assert sorted(p.name for p in path.parent.iterdir()) == ["depth", "frames.jsonl", "images"]


# ------------------------------------------------------------------ one writer per sequence (issue 15)
def test_a_second_annotate_of_the_same_sequence_is_refused_naming_the_owner_pid(tmp_path, gemini_key):
    import subprocess
    import sys

    root = make_dataset(tmp_path / "ds", stored=True)
    frames_path = root / "sequences" / "walk" / "frames.jsonl"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from pathlib import Path; "
            "from vlmgloc.perception.annotate import SequenceLock; "
            f"lock = SequenceLock(Path({str(frames_path)!r})).acquire(); print('held', flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(Exception, match=f"already being annotated by pid {holder.pid}"):
            annotate_sequence(Dataset.open(root), "walk", client=client_for("http://127.0.0.1:9", tmp_path / "c"))
    finally:
        holder.kill()
        holder.wait()
    with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER))]) as server:  # a killed owner leaves no stale lock
        report = annotate_sequence(Dataset.open(root), "walk", client=client_for(server.url, tmp_path / "c.sqlite"))
    assert report.ok == N_FRAMES


def test_concurrent_annotate_runs_one_writer_the_file_stays_valid(tmp_path, gemini_key):
    import threading

    root = make_dataset(tmp_path / "ds")
    errors: list[str] = []
    reports = []

    def one_run(index: int) -> None:
        try:
            with ScriptedServer([Reply(200, gemini_body(LAB_ANSWER), delay_s=0.05)]) as server:
                reports.append(
                    annotate_sequence(
                        Dataset.open(root), "walk", client=client_for(server.url, tmp_path / f"c{index}.sqlite")
                    )
                )
        except Exception as error:  # noqa: BLE001 (collected and checked below)
            errors.append(str(error))

    threads = [threading.Thread(target=one_run, args=(i,)) for i in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(reports) >= 1 and len(reports) + len(errors) == 3
    assert all("already being annotated" in e for e in errors)
    assert all(len(f["annotation"]["objects"]) == 2 for f in frames_of(root))
    assert read_lines(root)[-1] == "{this line is broken"
    assert sorted(p.name for p in (root / "sequences" / "walk").iterdir()) == ["depth", "frames.jsonl", "images"]


# ------------------------------------------------------------------ Ctrl-C and keys through the pipeline (issue 15)
def test_ctrl_c_cancels_in_flight_requests_and_writes_nothing(tmp_path, gemini_key):
    import time

    root = make_dataset(tmp_path / "ds", stored=True)
    original = read_lines(root)

    def script(record: Recorded, index: int) -> Reply:
        return Reply(200, gemini_body(LAB_ANSWER), delay_s=0.0 if index == 0 else 8.0)

    def interrupt(outcome) -> None:
        raise KeyboardInterrupt

    with ScriptedServer(script) as server:
        client = VlmClient(
            GeminiBackend(base_url=server.url, timeout_s=30),
            VlmCache(tmp_path / "c.sqlite"),
            Retrier(RetryPolicy(max_attempts=5)),
        )
        started = time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            annotate_sequence(
                Dataset.open(root),
                "walk",
                client=client,
                options=AnnotateOptions(max_concurrency=3),
                on_frame=interrupt,
            )
        elapsed = time.monotonic() - started
        hits = server.hits
    assert elapsed < 5.0, f"Ctrl-C took {elapsed:.1f} s to stop (in-flight requests kept running)"
    assert hits <= 4 and read_lines(root) == original
    assert not list((root / "sequences" / "walk").glob(".frames.jsonl.lock"))


def test_keys_never_reach_a_custom_server_or_the_frames(tmp_path, monkeypatch, gemini_key):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-real-openai-key-0123456789")
    monkeypatch.setenv("LOCAL_VLM_KEY", "local-server-key-ABCDEFGH")
    root = make_dataset(tmp_path / "ds")

    def echo(record: Recorded, index: int) -> Reply:
        token = record.headers.get("authorization", "")
        return Reply(200, openai_body(json.dumps([{"label": f"door {token}", "perm": "S", "conf": 0.9}])))

    with ScriptedServer(echo) as server:
        assert (
            main(
                [
                    "annotate",
                    str(root),
                    "--backend",
                    "openai",
                    "--model",
                    "m",
                    "--base-url",
                    server.url + "/v1",
                    "--cache",
                    str(tmp_path / "c.sqlite"),
                ]
            )
            == 0
        )
        first = [r.headers["authorization"] for r in server.requests]
        assert (
            main(
                [
                    "annotate",
                    str(root),
                    "--backend",
                    "openai",
                    "--model",
                    "m2",
                    "--base-url",
                    server.url + "/v1",
                    "--cache",
                    str(tmp_path / "c.sqlite"),
                    "--api-key-env",
                    "LOCAL_VLM_KEY",
                ]
            )
            == 0
        )
        second = [r.headers["authorization"] for r in server.requests[len(first) :]]
    assert set(first) == {"Bearer EMPTY"} and set(second) == {"Bearer local-server-key-ABCDEFGH"}
    assert frames_of(root)[0]["annotation"]["objects"][0]["label"] == "door Bearer ***"
    for path in [root / "sequences" / "walk" / "frames.jsonl", *tmp_path.glob("c.sqlite*")]:
        data = path.read_bytes()
        assert b"local-server-key-ABCDEFGH" not in data and b"sk-real-openai-key" not in data, path
