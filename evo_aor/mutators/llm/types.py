"""What travels between the mutator and an LLM backend: requests, replies, and the backend protocol."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2

from evo_aor.vocab import CallKind

CALL_KINDS = tuple(kind.value for kind in CallKind)

CHARS_PER_TOKEN = 3.0  # English prose runs near 4 characters a token and code near 3: an overestimate
TOOL_SCHEMA_TOKENS = 1_500  # the submit_program tool definition and the API's tool-use preamble
MAX_IMAGE_TOKENS = 1_600  # the API scales larger images down to about this
API_IMAGE_SIDE = 1_568  # ... and no side longer than this


@dataclass(frozen=True)
class TextPart:
    """A block of prompt text; `cache=True` marks a stable block worth a prompt-cache breakpoint."""

    text: str
    cache: bool = False


@dataclass(frozen=True)
class ImagePart:
    """A PNG on disk shown to the model (a key frame, a contact sheet), with an optional caption."""

    path: str
    caption: str = ""


Part = TextPart | ImagePart


@dataclass(frozen=True)
class LLMRequest:
    """One proposal request: the system prompt, the user content, and what the records need to know.

    `metadata` is for the caller and the records (island, parent id, `parent_source`, ...); it is
    never sent to a model.
    """

    kind: str
    system: tuple[TextPart, ...]
    content: tuple[Part, ...]
    max_tokens: int = 16000  # adaptive thinking counts against it, before the tool call
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in CALL_KINDS:
            raise ValueError(f"unknown request kind {self.kind!r}; expected one of {', '.join(CALL_KINDS)}")
        for part in (*self.system, *self.content):
            if not isinstance(part, TextPart | ImagePart):
                raise TypeError(f"request parts must be TextPart or ImagePart, not {type(part).__name__}")
        if any(isinstance(part, ImagePart) for part in self.system):
            raise TypeError("the system prompt holds text only")

    @property
    def images(self) -> tuple[ImagePart, ...]:
        return tuple(part for part in self.content if isinstance(part, ImagePart))

    def size(self, max_images: int = 8, max_image_side: int = API_IMAGE_SIDE) -> PromptSize:
        """Estimated input tokens with at most `max_images` images, each sent no larger than
        `max_image_side` on its long edge (the API's own limit by default)."""
        parts = (*self.system, *self.content)
        text = sum(len(p.text) if isinstance(p, TextPart) else len(p.caption) for p in parts)
        image_tokens = 0.0
        for part in self.images[:max_images]:
            image = cv2.imread(part.path, cv2.IMREAD_UNCHANGED)
            height, width = image.shape[:2] if image is not None else (max_image_side, max_image_side)
            scale = min(1.0, max_image_side / max(height, width))
            image_tokens += min(MAX_IMAGE_TOKENS, (width * scale) * (height * scale) / 750)
        return PromptSize(int(text / CHARS_PER_TOKEN) + TOOL_SCHEMA_TOKENS, int(image_tokens) + 1)

    def render(self, image_refs: list[str] | None = None) -> tuple[str, list[str]]:
        """The request as markdown, and the paths of its images in order.

        Images appear as `![caption](ref)`; `image_refs` (one per image) replaces their paths in the
        text, e.g. with the names of copies next to the markdown file.
        """
        paths = [part.path for part in self.images]
        refs = paths if image_refs is None else image_refs
        if len(refs) != len(paths):
            raise ValueError(f"{len(refs)} image references for {len(paths)} images")
        ref_iter = iter(refs)
        lines = [f"# {self.kind} request", "", "## System", ""]
        lines += [part.text.rstrip() + "\n" for part in self.system]
        lines += ["## Prompt", ""]
        for part in self.content:
            if isinstance(part, TextPart):
                lines.append(part.text.rstrip() + "\n")
            else:
                caption = part.caption or Path(part.path).name
                lines.append(f"![{caption}]({next(ref_iter)})\n")
        return "\n".join(lines), paths


@dataclass(frozen=True)
class PromptSize:
    """A generous estimate of a request's input tokens: its text (system prompt, tool definition and
    content) and its images, each counted as the API counts images, width x height / 750."""

    text_tokens: int
    image_tokens: int

    @property
    def tokens(self) -> int:
        return self.text_tokens + self.image_tokens


@dataclass(frozen=True)
class LLMReply:
    """What a backend got back for one request, successful or not.

    `tool_input` is the raw `submit_program` input (kept even when it fails validation, so a repair
    round can quote it); `error` is a one-line reason when the call failed or the input is unusable.
    `attempts` counts HTTP attempts, retries included.
    """

    tool_input: dict[str, Any] | None
    text: str
    model: str
    input_tokens: int
    output_tokens: int
    cache_read_tokens: int
    cache_write_tokens: int
    cost_usd: float
    latency_s: float
    attempts: int
    error: str | None
    stop_reason: str | None

    @property
    def ok(self) -> bool:
        return self.error is None and self.tool_input is not None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LLMReply:
        """Rebuild a reply from `to_dict` output; extra keys (a record's `kind`, ids) are ignored."""
        names = [f.name for f in dataclasses.fields(cls)]
        missing = [name for name in names if name not in data]
        if missing:
            raise ValueError(f"recorded reply lacks {', '.join(missing)}")
        return cls(**{name: data[name] for name in names})


class LLMBackend(Protocol):
    """Something that answers proposal requests: the API, a person or agent via files, or a recording.

    `complete` never raises for faults of the service (rate limits, outages, timeouts, bad replies):
    it returns a reply with `error` set once its retries are spent. It raises only for programming
    errors, such as an unreadable image path.
    """

    name: str
    concurrent: bool  # calls may run in threads beside evaluation (an API); False: answered in order
    answer_instructions: str  # how the prompt tells the model to answer (a tool call, a file)

    def complete(self, request: LLMRequest) -> LLMReply: ...

    def worst_case_cost_usd(self, request: LLMRequest) -> float:
        """The most this request could cost (its prompt at the uncached input price, plus max_tokens of
        output), reserved before it is made so a cost limit is never overshot."""
