"""The chat client against a real loopback server that breaks the protocol: bodies cut short,
connections closed mid-response, answers slower than the client's timeout. Every such attempt
is retried and recorded, and ``design-reward`` logs the round's ``no_response`` and goes on."""

from __future__ import annotations

import http.server
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from study.reward_design.client import ChatError, HTTPChatClient

MESSAGES = [{"role": "user", "content": "hello"}]
REPO = Path(__file__).resolve().parents[2]
STALL_S = 2.0  # how long a slow reply waits: far beyond the tests' timeout of TIMEOUT_S
TIMEOUT_S = 0.2


def _answer(content: str) -> bytes:
    return json.dumps({"choices": [{"index": 0, "message": {"role": "assistant",
                                                             "content": content}}]}).encode()


class BrokenChatServer:
    """A chat-completions server on 127.0.0.1 that replies to the n-th request as the n-th
    entry of ``script`` says (the last repeats): an answer's text, served whole, or one of
    ``BREAKAGES``, after which it closes the connection."""

    BREAKAGES = ("cut short", "headers only", "chunked cut short", "bad status line",
                 "closed at once", "slow", "stalls mid-body")

    def __init__(self, script: list[str]) -> None:
        self.script = script
        self.requests = 0
        self.release = threading.Event()  # ends the stalls when the test is over
        server = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                self.rfile.read(int(self.headers["Content-Length"]))
                server.requests += 1
                reply = server.script[min(server.requests, len(server.script)) - 1]
                self.close_connection = True
                server.reply(self, reply)

            def log_message(self, *args: object) -> None:
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        # A stalled reply finds the client gone: nothing to report.
        self.httpd.handle_error = lambda request, client_address: None
        self.thread = threading.Thread(target=self.httpd.serve_forever, args=(0.02,),
                                       daemon=True)  # polls often: a quick shutdown

    def reply(self, handler: http.server.BaseHTTPRequestHandler, reply: str) -> None:
        data = _answer("the answer" if reply in self.BREAKAGES else reply)
        out = handler.wfile
        if reply == "closed at once":
            return
        if reply == "bad status line":
            out.write(b"NONSENSE\r\n\r\n")
            return
        if reply == "slow":
            self.release.wait(STALL_S)
        handler.send_response(200)
        handler.send_header("Content-Type", "application/json")
        if reply == "chunked cut short":
            handler.send_header("Transfer-Encoding", "chunked")
            handler.end_headers()
            out.write(b"%x\r\n%s" % (len(data), data[:5]))
            return
        handler.send_header("Content-Length", str(len(data)))
        handler.end_headers()
        if reply == "headers only":
            return
        if reply == "stalls mid-body":
            out.write(data[:5])
            out.flush()
            self.release.wait(STALL_S)
            return
        out.write(data[:len(data) // 2] if reply == "cut short" else data)

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def __enter__(self) -> BrokenChatServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release.set()
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join()


def client_for(server: BrokenChatServer, sleeps: list[float], max_retries: int = 2
               ) -> HTTPChatClient:
    return HTTPChatClient(base_url=server.base_url, model="m", timeout_s=TIMEOUT_S,
                          max_retries=max_retries, backoff_s=0.01, sleep=sleeps.append)


# What each breakage's attempt is recorded as.
RECORDED_AS = {"cut short": "response cut short: ",
               "headers only": "response cut short: 0 of ",
               "chunked cut short": "response cut short: ",
               "bad status line": "broken HTTP response: BadStatusLine",
               "closed at once": "connection closed before a response",
               "slow": f"timeout after {TIMEOUT_S:g} s",
               "stalls mid-body": f"timeout after {TIMEOUT_S:g} s"}


@pytest.mark.parametrize("breakage", BrokenChatServer.BREAKAGES)
def test_a_broken_reply_is_retried_and_recorded(breakage: str) -> None:
    sleeps: list[float] = []
    with BrokenChatServer([breakage, "whole"]) as server:
        completion = client_for(server, sleeps).complete(MESSAGES, 0, 0)
    assert (completion.content, completion.attempts, sleeps) == ("whole", 2, [0.01])
    assert len(completion.errors) == 1 and completion.errors[0].startswith(RECORDED_AS[breakage])


@pytest.mark.parametrize("breakage", BrokenChatServer.BREAKAGES)
def test_a_server_that_always_breaks_is_a_chat_error_naming_every_attempt(breakage: str
                                                                          ) -> None:
    sleeps: list[float] = []
    started = time.perf_counter()
    with BrokenChatServer([breakage]) as server:
        with pytest.raises(ChatError, match="after 3 attempts") as caught:
            client_for(server, sleeps).complete(MESSAGES, 0, 0)
        assert server.requests == 3
    assert str(caught.value).count(RECORDED_AS[breakage]) == 3
    assert "\n" not in str(caught.value) and sleeps == [0.01, 0.02]
    assert time.perf_counter() - started < STALL_S  # the timeout, not the stall, ended each


def test_design_reward_logs_every_round_of_a_truncating_server_and_exits_1(tmp_path: Path
                                                                           ) -> None:
    out = tmp_path / "designed"
    with BrokenChatServer(["cut short"]) as server:
        run = subprocess.run(
            [sys.executable, "-m", "study", "design-reward", "--quiet", "--base-url",
             server.base_url, "--model", "m", "--rounds", "2", "--candidates", "2",
             "--max-retries", "1", "--backoff-s", "0", "--timeout-s", "5",
             "--set", "max_steps=20", "--out", str(out)],
            cwd=REPO, capture_output=True, text=True, timeout=120)
    assert run.returncode == 1, run.stderr
    assert "Traceback" not in run.stderr and "0 of 4 candidates accepted" in run.stdout
    assert server.requests == 4 * 2  # every candidate asked, each retried once
    records = [json.loads(line) for line in (out / "audit.jsonl").read_text().splitlines()]
    asked = [(r["round"], r["request"]) for r in records if r["kind"] == "request"]
    failed = {(r["round"], r["request"]): r["error"] for r in records
              if r["kind"] == "response"}
    verdicts = {(r["round"], r["request"]): r["verdict"] for r in records
                if r["kind"] == "verdict"}
    assert asked == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert set(failed) == set(verdicts) == set(asked)
    assert set(verdicts.values()) == {"no_response"}
    assert all(error.count("response cut short") == 2 for error in failed.values())
    assert records[-1] == {"kind": "end", "accepted": 0, "rejected": 4}
