"""The Anthropic Messages API as a proposal backend, through the official SDK."""

from __future__ import annotations

import base64
import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import anthropic
import cv2

from evo_aor.config import DEFAULT_MODEL
from evo_aor.mutators.llm.schema import SUBMIT_PROGRAM_TOOL, TOOL_NAME, SubmissionError, parse_submission
from evo_aor.mutators.llm.types import ImagePart, LLMReply, LLMRequest, TextPart
from evo_aor.secrets import take_secret

log = logging.getLogger(__name__)

MAX_CACHE_BREAKPOINTS = 4  # the API refuses a request with more cache_control markers


@dataclass(frozen=True)
class Price:
    """USD per million tokens. Cache writes at the 5-minute rate, the TTL of a plain ephemeral marker."""

    input: float
    output: float
    cache_write: float
    cache_read: float


# Read on 2026-12-13 from platform.claude.com (pricing page and model overviews, as indexed), with the
# 2026-10-07 cut of Sonnet 5.5 cache reads from $0.20 to $0.10. The longest matching prefix wins, so a
# dated id such as claude-sonnet-5-5-20260928 gets the Sonnet 5.5 row. Haiku 5.5: prompts up to 100K.
PRICES: dict[str, Price] = {
    "claude-sonnet-5-5": Price(2.00, 10.00, 2.50, 0.10),
    "claude-sonnet-5": Price(2.00, 10.00, 2.50, 0.20),
    "claude-sonnet-4": Price(3.00, 15.00, 3.75, 0.30),  # 4, 4.5, 4.6
    "claude-opus-5-5": Price(4.00, 20.00, 5.00, 0.20),
    "claude-opus-5": Price(5.00, 25.00, 6.25, 0.50),
    "claude-haiku-5-5": Price(0.10, 0.50, 0.125, 0.01),
    "claude-haiku-4-5": Price(1.00, 5.00, 1.25, 0.10),
}

# Models that answer a forced tool_choice ({"type": "tool"} or "any") with a 400; they get "auto", and
# a reply without the tool call comes back with `error` set for the caller's repair round.
NO_FORCED_TOOL_CHOICE = ("claude-sonnet-5-5", "claude-opus-5-5", "claude-fable-5-1")


def price_for(model: str) -> Price | None:
    matches = [prefix for prefix in PRICES if model.startswith(prefix)]
    return PRICES[max(matches, key=len)] if matches else None


def cost_usd(model: str, input_tokens: int, output_tokens: int, cache_read: int, cache_write: int) -> float:
    """The list price of one call; 0.0 (with a warning) for a model missing from PRICES."""
    price = price_for(model)
    if price is None:
        log.warning("no price for model %s; its cost is recorded as 0", model)
        return 0.0
    total = (
        input_tokens * price.input
        + output_tokens * price.output
        + cache_write * price.cache_write
        + cache_read * price.cache_read
    )
    return total / 1e6


class _AttemptCounter(anthropic.Middleware):
    """Counts the SDK's HTTP attempts per call: its middleware runs once per attempt, in the caller's thread."""

    def __init__(self) -> None:
        self._local = threading.local()

    def reset(self) -> None:
        self._local.attempts = 0

    @property
    def attempts(self) -> int:
        return getattr(self._local, "attempts", 0)

    def handle(self, request: anthropic.APIRequest, call_next: Any) -> Any:
        self._local.attempts = request.retries_taken + 1
        return call_next(request)


class AnthropicBackend:
    """Proposals from Claude: images as base64 PNG blocks, prompt caching, forced `submit_program` calls.

    Retries and timeouts are the SDK's: 408/409/429/5xx (529 overloaded included) and connection
    failures are retried up to `max_retries` times with its backoff, honouring `retry-after`;
    `timeout_s` bounds each attempt. `max_concurrency` bounds calls in flight across threads.
    The key comes from `api_key` or ANTHROPIC_API_KEY, which is then removed from the environment so
    no worker inherits it; the base URL is the SDK's own choice (ANTHROPIC_BASE_URL, else the API).
    """

    name = "anthropic"
    concurrent = True
    answer_instructions = "Call the `submit_program` tool exactly once."

    def __init__(
        self,
        model: str = DEFAULT_MODEL,
        max_retries: int = 4,
        timeout_s: float = 120.0,
        max_concurrency: int = 2,
        api_key: str | None = None,
        max_images: int = 8,
        max_image_side: int = 512,
        force_tool: bool | None = None,
    ) -> None:
        key = api_key if api_key is not None else take_secret("ANTHROPIC_API_KEY")
        if not key:
            raise ValueError("no Anthropic API key: set ANTHROPIC_API_KEY")
        if max_concurrency < 1:
            raise ValueError("max_concurrency must be at least 1")
        self.model = model
        self.max_retries = max_retries
        self.max_images = max_images
        self.max_image_side = max_image_side
        self.force_tool = not model.startswith(NO_FORCED_TOOL_CHOICE) if force_tool is None else force_tool
        self._key = key  # only to scrub it from error text
        self._attempts = _AttemptCounter()
        self._slots = threading.BoundedSemaphore(max_concurrency)
        self._client = anthropic.Anthropic(
            api_key=key, max_retries=max_retries, timeout=timeout_s, middleware=[self._attempts]
        )

    def __repr__(self) -> str:
        return f"AnthropicBackend(model={self.model!r}, max_retries={self.max_retries})"

    def complete(self, request: LLMRequest) -> LLMReply:
        params = self.build_params(request)
        with self._slots:
            self._attempts.reset()
            start = time.monotonic()
            try:
                message = self._client.messages.create(**params)
            except (anthropic.AnthropicError, json.JSONDecodeError) as error:
                # JSONDecodeError: a 200 whose body is not JSON, which the SDK lets through unwrapped.
                return self._failure(self._describe(error), time.monotonic() - start)
            latency = time.monotonic() - start
            attempts = self._attempts.attempts
        return self._reply(message, latency, attempts)

    def worst_case_cost_usd(self, request: LLMRequest) -> float:
        """Upper bound of one call's cost: every prompt token at the higher of the input and
        cache-write prices, and max_tokens of output. Prompt tokens are estimated, generously."""
        price = price_for(self.model)
        if price is None:
            return 0.0
        prompt_tokens = request.size(self.max_images, self.max_image_side).tokens
        return (prompt_tokens * max(price.input, price.cache_write) + request.max_tokens * price.output) / 1e6

    def build_params(self, request: LLMRequest) -> dict[str, Any]:
        """The keyword arguments of `messages.create` for `request`."""
        system = [{"type": "text", "text": part.text} for part in request.system]
        content: list[dict[str, Any]] = []
        cached: list[dict[str, Any]] = [system[-1]] if system else []  # the system prompt is always stable
        cached += [block for block, part in zip(system, request.system, strict=True) if part.cache]
        shown = 0
        for part in request.content:
            if isinstance(part, TextPart):
                content.append({"type": "text", "text": part.text})
                if part.cache:
                    cached.append(content[-1])
            elif shown < self.max_images:
                if part.caption:
                    content.append({"type": "text", "text": part.caption})
                content.append(self._image_block(part))
                shown += 1
            else:
                note = f"[image left out, {self.max_images} per request: {part.caption or Path(part.path).name}]"
                content.append({"type": "text", "text": note})
        for block in _last_in_order(cached, system + content, MAX_CACHE_BREAKPOINTS):
            block["cache_control"] = {"type": "ephemeral"}
        params: dict[str, Any] = {
            "model": self.model,
            "max_tokens": request.max_tokens,
            "messages": [{"role": "user", "content": content}],
            "tools": [SUBMIT_PROGRAM_TOOL],
            "tool_choice": {"type": "tool", "name": TOOL_NAME} if self.force_tool else {"type": "auto"},
        }
        if system:
            params["system"] = system
        return params

    def _image_block(self, part: ImagePart) -> dict[str, Any]:
        image = cv2.imread(part.path, cv2.IMREAD_UNCHANGED)
        if image is None:
            raise FileNotFoundError(f"cannot read image {part.path}")
        height, width = image.shape[:2]
        scale = self.max_image_side / max(height, width)
        if scale < 1.0:
            size = (max(1, round(width * scale)), max(1, round(height * scale)))
            image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        ok, png = cv2.imencode(".png", image)
        if not ok:
            raise ValueError(f"cannot encode image {part.path} as PNG")
        data = base64.standard_b64encode(png.tobytes()).decode("ascii")
        return {"type": "image", "source": {"type": "base64", "media_type": "image/png", "data": data}}

    def _reply(self, message: Any, latency: float, attempts: int) -> LLMReply:
        blocks = list(message.content or [])
        tool = next((b for b in blocks if b.type == "tool_use" and b.name == TOOL_NAME), None)
        # Adaptive thinking returns the model's notes before the tool call as thinking blocks.
        text = "\n".join(b.text if b.type == "text" else b.thinking for b in blocks if _has_text(b))
        usage = message.usage
        tokens = {
            "input_tokens": usage.input_tokens,
            "output_tokens": usage.output_tokens,
            "cache_read_tokens": usage.cache_read_input_tokens or 0,
            "cache_write_tokens": usage.cache_creation_input_tokens or 0,
        }
        tool_input = tool.input if tool is not None else None
        error = None
        if tool is None:
            error = f"the reply has no {TOOL_NAME} call (stop_reason {message.stop_reason})"
        else:
            try:
                parse_submission(tool_input)
            except SubmissionError as fault:
                cut = "; the reply stopped at max_tokens" if message.stop_reason == "max_tokens" else ""
                error = f"invalid {TOOL_NAME} input: {fault}{cut}"
        return LLMReply(
            tool_input=tool_input,
            text=text,
            model=message.model,
            cost_usd=cost_usd(
                message.model,
                tokens["input_tokens"],
                tokens["output_tokens"],
                tokens["cache_read_tokens"],
                tokens["cache_write_tokens"],
            ),
            latency_s=latency,
            attempts=attempts,
            error=error,
            stop_reason=message.stop_reason,
            **tokens,
        )

    def _failure(self, error: str, latency: float) -> LLMReply:
        return LLMReply(
            tool_input=None,
            text="",
            model=self.model,
            input_tokens=0,
            output_tokens=0,
            cache_read_tokens=0,
            cache_write_tokens=0,
            cost_usd=0.0,
            latency_s=latency,
            attempts=self._attempts.attempts,
            error=error,
            stop_reason=None,
        )

    def _describe(self, error: Exception) -> str:
        """One line for the records: the error class and message, never the key."""
        if isinstance(error, json.JSONDecodeError):
            text = f"the response body is not JSON ({error.msg} at character {error.pos})"
        else:
            text = f"{type(error).__name__}: {error}"
        text = " ".join(text.replace(self._key, "[key]").split())
        return text if len(text) <= 400 else text[:397] + "..."


def _has_text(block: Any) -> bool:
    return (block.type == "text" and bool(block.text)) or (block.type == "thinking" and bool(block.thinking))


def _last_in_order(chosen: list[dict[str, Any]], blocks: list[dict[str, Any]], limit: int) -> list[dict[str, Any]]:
    """The last `limit` of the chosen blocks in prompt order: a later breakpoint also caches what precedes it."""
    chosen_ids = {id(block) for block in chosen}
    return [block for block in blocks if id(block) in chosen_ids][-limit:]
