"""Chat-completions clients: a live one over HTTP (stdlib only) and a replay of a recorded log.

Both answer ``complete(messages, round_index, request_index) -> Completion``. The live client
POSTs ``{"model", "messages", "temperature"}`` to ``<base_url>/chat/completions`` (the OpenAI
protocol; ``base_url`` ends in ``/v1`` for OpenAI itself) and reads
``choices[0].message.content``. It retries a timeout, a connection that fails or breaks
while it connects, sends or reads (any ``OSError``: refused, reset, closed), a broken HTTP
response (any ``http.client.HTTPException``: a body cut short, a bad status line), HTTP 429 and
HTTP 5xx, up to ``max_retries`` more times, waiting ``backoff_s · 2^attempt`` (or the server's
``Retry-After``, at most ``MAX_RETRY_AFTER_S``) in between; each failed attempt is a line of
the ``Completion``'s ``errors`` (the audit log's response record), or of the ``ChatError`` when
no attempt succeeds. Any other answer fails at once. The API key goes in the ``Authorization``
header and nowhere else: it is not part of any object this module returns, and it is never
written to the audit log.

The replay client serves the responses of an audit log in order, keyed by (round, request
index), and refuses a request whose messages differ from the recorded ones: a replay is the
same run, or an error that says where it diverged.
"""

from __future__ import annotations

import http.client
import json
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

MAX_RETRY_AFTER_S = 60.0
RETRYABLE_STATUS = frozenset({408, 409, 429, 500, 502, 503, 504})

Messages = list[dict[str, str]]


class ChatError(RuntimeError):
    """The endpoint gave no usable answer (after the retries, where they apply)."""


class ReplayMismatch(ValueError):
    """The run asked for something the recorded log does not hold."""


@dataclass(frozen=True)
class Completion:
    content: str
    attempts: int  # HTTP requests it took (1 without retries; as recorded, when replayed)
    model: str
    errors: tuple[str, ...] = ()  # what the retried attempts failed with


class ChatClient(Protocol):
    def complete(self, messages: Messages, round_index: int, request_index: int) -> Completion:
        ...


@dataclass
class HTTPChatClient:
    """An OpenAI-compatible chat-completions endpoint."""

    base_url: str
    model: str
    api_key: str = field(default="", repr=False)
    temperature: float = 1.0
    timeout_s: float = 120.0
    max_retries: int = 3
    backoff_s: float = 2.0
    sleep: Callable[[float], None] = time.sleep  # the tests record the back-off with this

    def complete(self, messages: Messages, round_index: int, request_index: int) -> Completion:
        body = json.dumps({"model": self.model, "messages": messages,
                           "temperature": self.temperature}).encode("utf-8")
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        url = self.base_url.rstrip("/") + "/chat/completions"
        errors: list[str] = []
        for attempt in range(self.max_retries + 1):
            request = urllib.request.Request(url, data=body, headers=headers, method="POST")
            wait = self.backoff_s * 2**attempt
            try:
                with urllib.request.urlopen(request, timeout=self.timeout_s) as response:
                    payload = response.read()
                return Completion(_content_of(payload), attempt + 1, self.model, tuple(errors))
            except urllib.error.HTTPError as err:
                detail = _error_detail(err)
                if err.code not in RETRYABLE_STATUS:
                    raise ChatError(f"HTTP {err.code} from {url}: {detail}") from None
                errors.append(f"HTTP {err.code}: {detail}")
                wait = _retry_after(err, wait)
            except urllib.error.URLError as err:  # raised while connecting or sending
                if not isinstance(err.reason, OSError):
                    raise ChatError(f"{url}: {err.reason}") from None
                errors.append(_transport_failure(err.reason, self.timeout_s))
            # Raised bare while the response is read: its status line, headers or body.
            except (http.client.HTTPException, OSError) as err:
                errors.append(_transport_failure(err, self.timeout_s))
            if attempt < self.max_retries:
                self.sleep(wait)
        raise ChatError(f"no answer from {url} after {self.max_retries + 1} attempts: "
                        + "; ".join(errors))


def _content_of(payload: bytes) -> str:
    try:
        data = json.loads(payload)
        content = data["choices"][0]["message"]["content"]
    except (ValueError, KeyError, IndexError, TypeError):
        raise ChatError("the endpoint's answer has no choices[0].message.content") from None
    if not isinstance(content, str):
        raise ChatError("choices[0].message.content is not a string")
    return content


def _transport_failure(err: http.client.HTTPException | OSError, timeout_s: float) -> str:
    """One attempt's failure to connect, send or read, as one line."""
    if isinstance(err, TimeoutError):
        return f"timeout after {timeout_s:g} s"
    if isinstance(err, http.client.IncompleteRead):
        expected = "" if err.expected is None else f" of {len(err.partial) + err.expected}"
        return f"response cut short: {len(err.partial)}{expected} bytes read"
    if isinstance(err, http.client.RemoteDisconnected):
        return f"connection closed before a response: {err}"
    if isinstance(err, http.client.HTTPException):  # its text may be the server's own line
        return f"broken HTTP response: {type(err).__name__}: {_one_line(str(err))}"
    return f"connection failed: {err}"


def _one_line(text: str) -> str:
    """``text`` (a server's words) fit for a one-line error."""
    return " ".join(text.split())[:300]


def _error_detail(err: urllib.error.HTTPError) -> str:
    try:
        text = err.read(2000).decode("utf-8", "replace")
    except (http.client.HTTPException, OSError):  # an error body cut short says nothing
        text = ""
    return _one_line(text) or str(err.reason)


def _retry_after(err: urllib.error.HTTPError, default: float) -> float:
    value = err.headers.get("Retry-After") if err.headers else None
    try:
        return min(max(float(value), 0.0), MAX_RETRY_AFTER_S) if value else default
    except ValueError:
        return default  # an HTTP date: use our own back-off


class ReplayChatClient:
    """Serves the responses of a recorded audit log; no network."""

    def __init__(self, log_path: Path) -> None:
        self.log_path = Path(log_path)
        self.requests: dict[tuple[int, int], Messages] = {}
        self.responses: dict[tuple[int, int], dict] = {}
        for record in read_audit_log(self.log_path):
            key = (record.get("round"), record.get("request"))
            if record["kind"] == "request":
                self.requests[key] = record["messages"]
            elif record["kind"] == "response":
                self.responses[key] = record

    def complete(self, messages: Messages, round_index: int, request_index: int) -> Completion:
        key = (round_index, request_index)
        if key not in self.requests:
            raise ReplayMismatch(f"{self.log_path}: the log has no request {request_index} of "
                                 f"round {round_index}")
        recorded = self.requests[key]
        if recorded != messages:
            raise ReplayMismatch(f"{self.log_path}: round {round_index} request "
                                 f"{request_index}: the prompt differs from the log "
                                 f"({_first_difference(recorded, messages)})")
        response = self.responses.get(key)
        if response is None:
            raise ReplayMismatch(f"{self.log_path}: the log has no response to request "
                                 f"{request_index} of round {round_index}")
        if response.get("error"):
            raise ChatError(response["error"])
        return Completion(response["content"], int(response.get("attempts", 1)),
                          str(response.get("model", "")), tuple(response.get("errors", ())))


def _first_difference(recorded: Messages, asked: Messages) -> str:
    if len(recorded) != len(asked):
        return f"{len(recorded)} messages recorded, {len(asked)} now"
    for i, (a, b) in enumerate(zip(recorded, asked, strict=True)):
        if a == b:
            continue
        old, new = a.get("content", ""), b.get("content", "")
        if a.get("role") != b.get("role"):
            return f"message {i}: role {a.get('role')!r} recorded, {b.get('role')!r} now"
        for line_no, (x, y) in enumerate(zip(old.splitlines(), new.splitlines(),
                                             strict=False), 1):
            if x != y:
                return f"message {i}, line {line_no}: recorded {x[:120]!r}, now {y[:120]!r}"
        return f"message {i}: {len(old.splitlines())} lines recorded, {len(new.splitlines())} now"
    return "no difference found"


def read_audit_log(path: Path) -> list[dict]:
    """The records of a JSONL audit log; ``ReplayMismatch`` if it cannot be read."""
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except OSError as err:
        raise ReplayMismatch(f"{path}: cannot read the log ({err.strerror})") from None
    except UnicodeDecodeError:
        raise ReplayMismatch(f"{path}: not UTF-8 text, so not an audit log") from None
    records = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except ValueError:
            raise ReplayMismatch(f"{path}: line {number} is not JSON") from None
        if not isinstance(record, dict) or "kind" not in record:
            raise ReplayMismatch(f"{path}: line {number} is not an audit record")
        records.append(record)
    if not records or records[0]["kind"] != "config":
        raise ReplayMismatch(f"{path}: not a design-reward audit log (no config record first)")
    return records
