"""A loopback stand-in for the Anthropic Messages API that drives the real SDK in tests.

It answers POST /v1/messages with scripted items in order (or a fallback), records every request
(headers and body), and behaves the way the API documentation describes the current models. The
documented behaviours it models (platform.claude.com: the Messages API reference, errors, prompt
caching, thinking and its troubleshooting table, and "What's new in Claude Sonnet 5.5"):

- Authentication: a request without `x-api-key` (or a bearer token) is a 401 `authentication_error`.
- Request shape: `model`, `max_tokens` and a non-empty `messages` list are required (400
  `invalid_request_error` otherwise); a `tool_choice` of type `tool` must name a tool of the request.
- Forced tool use: on Claude Sonnet 5.5 and Opus 5.5, a `tool_choice` of type `tool` or `any` is a
  400 `invalid_request_error` ("forced tool use returns an error"); `auto` and `none` are accepted.
- Thinking: adaptive thinking is on by default on the Claude 5-generation models, so a reply carries
  a `thinking` block (with a `signature`; its text omitted, the default `display`) before the
  `tool_use` block, and text the model writes between tool calls also comes back as `thinking`.
  `thinking: {"type": "disabled"}` is a 400 on Sonnet 5.5 (which takes `between_tools` instead) and
  on Opus 5.5.
- Usage: `input_tokens` (uncached input), `output_tokens`, `cache_creation_input_tokens` and
  `cache_read_input_tokens`. The prefix up to the last `cache_control` marker is written to the
  cache the first time it is seen and read from it after, if it is at least the model's minimum
  cacheable length (512 tokens on Sonnet 5.5, 1,024 on the others); tokens are counted as about 4
  characters each, images as width x height / 750.
- Faults, as the API returns them: 429 `rate_limit_error` with `retry-after`, 500 `api_error`, 529
  `overloaded_error`, a dropped connection, a 200 whose body is not JSON, and replies without the
  tool call (`stop_reason` `end_turn`) or cut at `max_tokens`.
- Latency: every answer can be delayed by `latency_s` (the server) or `delay_s` (one item).
"""

from __future__ import annotations

import base64
import itertools
import json
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

FAULTS = ("rate_limit", "server_error", "overloaded", "drop", "bad_json")
_STATUS = {
    "rate_limit": (429, "rate_limit_error", "Number of request tokens has exceeded your rate limit."),
    "server_error": (500, "api_error", "Internal server error"),
    "overloaded": (529, "overloaded_error", "Overloaded"),
}
NO_FORCED_TOOL_USE = ("claude-sonnet-5-5", "claude-opus-5-5")
NO_DISABLED_THINKING = {"claude-sonnet-5-5": "between_tools", "claude-opus-5-5": "adaptive"}
ADAPTIVE_BY_DEFAULT = ("claude-sonnet-5", "claude-opus-5", "claude-fable-5")
CHARS_PER_TOKEN = 4
THINKING_TOKENS = 350  # billed as output on every reply with a thinking block


@dataclass(frozen=True)
class Scripted:
    """One scripted answer. With no `fault`, a message whose content is `text` (if any) and a
    `submit_program` call with `tool_input` (if not None). `delay_s` waits before answering;
    `usage` replaces the counted token usage."""

    tool_input: dict[str, Any] | None = None
    text: str = ""
    fault: str | None = None
    retry_after: float | None = None
    delay_s: float = 0.0
    stop_reason: str | None = None  # default: tool_use with a tool call, end_turn without
    usage: dict[str, int] | None = None

    def __post_init__(self) -> None:
        if self.fault is not None and self.fault not in FAULTS:
            raise ValueError(f"unknown fault {self.fault!r}")


@dataclass(frozen=True)
class Recorded:
    """A request as the server received it."""

    path: str
    headers: dict[str, str]
    body_text: str
    arrived: float

    @property
    def body(self) -> dict[str, Any]:
        return json.loads(self.body_text)


class MessagesServer:
    """Serves on 127.0.0.1 at a free port; `url` is the base URL to hand the SDK."""

    def __init__(self, latency_s: float = 0.0) -> None:
        self.latency_s = latency_s
        self.requests: list[Recorded] = []
        self.fallback: Scripted | None = None  # answers once the script is used up
        self.responder: Callable[[dict[str, Any]], Scripted] | None = None  # or this, from the request body
        self.max_in_flight = 0
        self.busy: list[tuple[float, float]] = []  # wall-clock (arrived, answered) of every request
        self._script: list[Scripted] = []
        self._lock = threading.Lock()
        self._in_flight = 0
        self._ids = itertools.count(1)
        self._cached: set[str] = set()
        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), self._handler_class())
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(target=self._httpd.serve_forever, args=(0.05,), daemon=True)

    @property
    def url(self) -> str:
        host, port = self._httpd.server_address[:2]
        return f"http://{host}:{port}"

    def script(self, *items: Scripted) -> None:
        with self._lock:
            self._script.extend(items)

    @property
    def unused(self) -> int:
        with self._lock:
            return len(self._script)

    def start(self) -> MessagesServer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()

    def _next(self, recorded: Recorded) -> Scripted | None:
        with self._lock:
            self.requests.append(recorded)
            self._in_flight += 1
            self.max_in_flight = max(self.max_in_flight, self._in_flight)
            if self._script:
                return self._script.pop(0)
        if self.responder is not None and recorded.path == "/v1/messages":
            return self.responder(recorded.body)
        return self.fallback

    def _done(self, arrived_wall: float) -> None:
        with self._lock:
            self._in_flight -= 1
            self.busy.append((arrived_wall, time.time()))

    def message(self, item: Scripted, body: dict[str, Any]) -> dict[str, Any]:
        number = next(self._ids)
        model = body["model"]
        thinking = model.startswith(ADAPTIVE_BY_DEFAULT) and body.get("thinking", {}).get("type") != "disabled"
        content: list[dict[str, Any]] = []
        if thinking:
            content.append({"type": "thinking", "thinking": "", "signature": f"sig{number:04d}"})
        if item.text:
            kind = "thinking" if thinking else "text"  # text between tool calls comes back as thinking
            content.append(
                {"type": "thinking", "thinking": item.text, "signature": f"sig{number:04d}b"}
                if kind == "thinking"
                else {"type": "text", "text": item.text}
            )
        if item.tool_input is not None:
            content.append(
                {"type": "tool_use", "id": f"toolu_{number:04d}", "name": "submit_program", "input": item.tool_input}
            )
        stop = item.stop_reason or ("tool_use" if item.tool_input is not None else "end_turn")
        return {
            "id": f"msg_{number:04d}",
            "type": "message",
            "role": "assistant",
            "model": model,
            "content": content,
            "stop_reason": stop,
            "stop_sequence": None,
            "usage": item.usage or self._usage(body, item, thinking),
        }

    def _usage(self, body: dict[str, Any], item: Scripted, thinking: bool) -> dict[str, int]:
        blocks = [*body.get("system", []), *[b for m in body["messages"] for b in _content(m)]]
        tokens = [_tokens(block) for block in blocks]
        marked = [i for i, block in enumerate(blocks) if "cache_control" in block]
        cached = sum(tokens[: marked[-1] + 1]) if marked else 0
        minimum = 512 if body["model"].startswith("claude-sonnet-5-5") else 1024
        write = read = 0
        if cached >= minimum:
            prefix = json.dumps([body["model"], blocks[: marked[-1] + 1]], sort_keys=True)
            with self._lock:
                if prefix in self._cached:
                    read = cached
                else:
                    self._cached.add(prefix)
                    write = cached
        output = len(json.dumps(item.tool_input or "")) // CHARS_PER_TOKEN + (THINKING_TOKENS if thinking else 0)
        return {
            "input_tokens": sum(tokens) - write - read,
            "output_tokens": output + len(item.text) // CHARS_PER_TOKEN,
            "cache_creation_input_tokens": write,
            "cache_read_input_tokens": read,
        }

    def _handler_class(self) -> type[BaseHTTPRequestHandler]:
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, format: str, *args: Any) -> None:  # keep test output quiet
                pass

            def do_POST(self) -> None:
                length = int(self.headers.get("content-length", 0))
                body = self.rfile.read(length).decode("utf-8")
                recorded = Recorded(self.path, {k.lower(): v for k, v in self.headers.items()}, body, time.monotonic())
                arrived_wall = time.time()
                item = server._next(recorded)
                try:
                    self._answer(item, recorded)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up waiting (a timeout test)
                finally:
                    server._done(arrived_wall)

            def _answer(self, item: Scripted | None, recorded: Recorded) -> None:
                if self.path != "/v1/messages":
                    return self._send(404, _error("not_found_error", f"no route {self.path}"))
                if not (recorded.headers.get("x-api-key") or recorded.headers.get("authorization")):
                    return self._send(401, _error("authentication_error", "x-api-key header is required"))
                invalid = _invalid(recorded.body)
                if invalid:
                    return self._send(400, _error("invalid_request_error", invalid))
                if item is None:
                    return self._send(400, _error("invalid_request_error", "test script exhausted"))
                if item.delay_s or server.latency_s:
                    time.sleep(item.delay_s or server.latency_s)
                headers = {} if item.retry_after is None else {"retry-after": f"{item.retry_after:g}"}
                if item.fault == "drop":
                    self.close_connection = True
                    self.connection.shutdown(socket.SHUT_RDWR)
                elif item.fault == "bad_json":
                    self._send(200, b'{"id": "msg_broken", "type": "message", "content": [', headers)
                elif item.fault in _STATUS:
                    status, kind, text = _STATUS[item.fault]
                    self._send(status, _error(kind, text), headers)
                else:
                    self._send(200, json.dumps(server.message(item, recorded.body)).encode(), headers)

            def _send(self, status: int, body: bytes, headers: dict[str, str] | None = None) -> None:
                self.send_response(status)
                self.send_header("content-type", "application/json")
                self.send_header("content-length", str(len(body)))
                self.send_header("request-id", f"req_{len(server.requests):04d}")
                for name, value in (headers or {}).items():
                    self.send_header(name, value)
                self.end_headers()
                self.wfile.write(body)

        return Handler


def _invalid(body: dict[str, Any]) -> str | None:
    """The API's 400 message for a request it refuses, or None."""
    for key in ("model", "max_tokens", "messages"):
        if key not in body:
            return f"{key}: Field required"
    if not body["messages"]:
        return "messages: at least one message is required"
    model = body["model"]
    choice = body.get("tool_choice", {}).get("type")
    if choice in ("tool", "any") and model.startswith(NO_FORCED_TOOL_USE):
        return f"tool_choice of type {choice!r} forces tool use, which {model} does not support; use 'auto'"
    if choice == "tool" and body["tool_choice"].get("name") not in {t.get("name") for t in body.get("tools", [])}:
        return "tool_choice.name: no tool of that name in tools"
    thinking = body.get("thinking", {}).get("type")
    for prefix, instead in NO_DISABLED_THINKING.items():
        if thinking == "disabled" and model.startswith(prefix):
            return f'"thinking.type.disabled" is not supported for this model. Use "thinking.type.{instead}"'
    return None


def _content(message: dict[str, Any]) -> list[dict[str, Any]]:
    content = message.get("content", [])
    return [{"type": "text", "text": content}] if isinstance(content, str) else content


def _tokens(block: dict[str, Any]) -> int:
    if block.get("type") == "image":
        width, height = _png_size(block["source"]["data"])
        return min(1600, width * height // 750)
    return len(block.get("text", "")) // CHARS_PER_TOKEN + 1


def _png_size(data: str) -> tuple[int, int]:
    header = base64.b64decode(data[:64])
    return struct.unpack(">II", header[16:24])


def _error(kind: str, message: str) -> bytes:
    return json.dumps({"type": "error", "error": {"type": kind, "message": message}}).encode()
