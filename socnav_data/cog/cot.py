r"""Navigation chain-of-thought (paper appendix, "Navigation Chain-of-Thought Construction"): the prompt,
the frame conversion, the strict answer parser and the action implied by a sample's true future.

Prompt. `PAPER_TEMPLATE` is the paper's prompt template figure (`fig:supp_cot_prompt`) as plain text,
transliterated from its LaTeX by fixed rules (tested against the .tex): `\\` ends a line, `\\[..]` ends a
paragraph (a blank line), `\emph{X}`/`\texttt{X}`/`$X$` are X, `\_` is _, `\textbackslash ` is a
backslash, `\;` (a thin space) is nothing, `~` is a space, and a list item `\hspace*{1em}-- X` is
"  - X". `PROMPT_TEMPLATE` appends one line of our own holding the instance's coordinates
(`Scene information (metres): [[X, Y], ...]`); `PROMPT_VERSION` is the sha256 of that whole template, so
any change to the wording or to how an instance is filled in is a new version.

Positions. The template takes `[[h1], [h2], [h3], [h4], [current], [goal]]` "together with the
corresponding observation images in the same order": four past positions, the current one and the goal.
A point-goal sample holds six observations o_{t-5}..o_t (history slots 0..5, slot 5 = t). The prompt
uses the four most recent past slots, o_{t-4}..o_{t-1} (slots 1..4, contiguous with the current frame,
as the template's "past and current coordinates" read), then slot 5, then the goal: five coordinates
with an image each (the goal has none), so five images in that order. A sample with any of slots 1..5
masked (the first seconds of an Episode) is not sent: a counted drop `masked_history`.

Frames. Our robot frame at t is x forward, y left (metres). The template's is +Y forward, +X right:
    X_template = -y_ours,   Y_template = x_ours        (`to_template_xy`; `from_template_xy` inverts it)
Coordinates are written with `decimals` (default 2: centimetres) fixed decimals; -0.00 is written 0.00.

Parser (`parse_answer`). The answer must be `[CoT]<text>[\CoT][Decision]<action>[\Decision]`: each of the
four markers exactly once, in that order, spelled exactly so (case-sensitive; `[/CoT]` is not `[\CoT]`).
Whitespace around and between the two blocks is tolerated (models end with a newline); any other text
outside them is `extra_text`. The CoT is stripped and must not be empty; the decision, stripped, must be
one of `ACTIONS` spelled exactly as the template spells it (case-sensitive). Rejections are named by
`REJECT_REASONS`, checked in that order; an answer that fails while the server said it stopped at its
token limit (`finish_reason == "length"`) is `truncated` instead (raise `max_tokens`).

Implied action (`implied_action`). From the sample's true future A_{t+1..t+5} (robot frame at t): the
displacement d to the furthest valid waypoint among the first `horizon`. |d| < `stop_radius_m` (0.2 m):
Stay Still. Else by the bearing a = atan2(d_y, d_x) in degrees (0 forward, + left), each sector centred on
its action's direction (0, +-45, +-90, 180) with the bisectors as bounds:
    |a| <= 22.5 Go Straight;  22.5 < a <= 67.5 Move Forward-Left;  -67.5 <= a < -22.5 Move Forward-Right;
    67.5 < a <= 135 Move Left;  -135 <= a < -67.5 Move Right;  |a| > 135 Move Backward.
No valid waypoint: None (the sample is dropped as `no_future`).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

PAPER_TEMPLATE = r"""Role and task description:
You are now the Thinking Module of a professional navigation AI system. Your single core task is to generate, for every movement of a quadruped robot dog, a comprehensive, in-depth, and logically rigorous Chain of Thought (CoT), and then output a clear movement decision. This CoT must integrate all available environmental information and explain why the final decision is the optimal choice under the current situation.

Workflow (you must strictly follow these three steps, without omission or reordering):
1. Comprehensive analysis: parse all input information, including the robot's own state, the goal position, and environmental perception.
2. CoT generation: based on your analysis, build a structured, logically sound reasoning process and evaluate all plausible alternatives.
3. Final decision: select one and only one action from the candidate action space, and output it in the specified format.

Input information:
1. Scene information:
a. Format: [[history_coord_1], [history_coord_2], [history_coord_3], [history_coord_4], [current_coord], [goal_coord]] together with the corresponding observation images in the same order.
b. Interpretation: this sequence represents the robot dog's past and current coordinates, followed by the target coordinate.
c. Coordinate system: the positive Y direction corresponds to forward, and the positive X direction corresponds to right.

2. Candidate action space:
  - Go Straight
  - Stay Still
  - Move Backward
  - Move Forward-Left
  - Move Forward-Right
  - Move Left
  - Move Right

Output requirements:
You must generate a single, continuous block of text (no meaningless spaces, blank lines, or extra line breaks). Absolutely no additional explanations, headings, greetings, or apologies are allowed. You must strictly follow the format below:
[CoT]...[\CoT][Decision]...[\Decision]"""  # noqa: E501 (the paper's lines)

SCENE_LINE = "Scene information (metres): {scene}"
PROMPT_TEMPLATE = PAPER_TEMPLATE + "\n\n" + SCENE_LINE
PROMPT_VERSION = hashlib.sha256(PROMPT_TEMPLATE.encode()).hexdigest()

GO_STRAIGHT, STAY_STILL, MOVE_BACKWARD = "Go Straight", "Stay Still", "Move Backward"
FORWARD_LEFT, FORWARD_RIGHT, MOVE_LEFT, MOVE_RIGHT = "Move Forward-Left", "Move Forward-Right", "Move Left", "Move Right"
ACTIONS = (GO_STRAIGHT, STAY_STILL, MOVE_BACKWARD, FORWARD_LEFT, FORWARD_RIGHT, MOVE_LEFT, MOVE_RIGHT)  # the template's order

HISTORY_SLOTS = (1, 2, 3, 4)  # o_{t-4} .. o_{t-1} of a sample's six slots o_{t-5} .. o_t
CURRENT_SLOT = 5
PROMPT_SLOTS = (*HISTORY_SLOTS, CURRENT_SLOT)  # the observations sent, one image each, in this order

COT_OPEN, COT_CLOSE = "[CoT]", "[\\CoT]"
DECISION_OPEN, DECISION_CLOSE = "[Decision]", "[\\Decision]"
MARKERS = (COT_OPEN, COT_CLOSE, DECISION_OPEN, DECISION_CLOSE)
REJECT_REASONS = ("empty_answer", "no_cot", "no_cot_end", "no_decision", "no_decision_end", "duplicate_block",
                  "wrong_order", "extra_text", "empty_cot", "empty_decision", "unknown_action", "truncated")

STRAIGHT_DEG, DIAGONAL_DEG, SIDE_DEG = 22.5, 67.5, 135.0  # sector bounds: bisectors of 0, 45, 90, 180 degrees


def to_template_xy(xy_m: np.ndarray | Sequence[float]) -> np.ndarray:
    """Robot-frame points [..., 2] (x forward, y left) -> the template's frame (X right, Y forward)."""
    xy = np.asarray(xy_m, dtype=np.float64)
    return np.stack([-xy[..., 1], xy[..., 0]], axis=-1)


def from_template_xy(xy_tpl: np.ndarray | Sequence[float]) -> np.ndarray:
    """The template's frame (X right, Y forward) -> robot-frame points (x forward, y left)."""
    xy = np.asarray(xy_tpl, dtype=np.float64)
    return np.stack([xy[..., 1], -xy[..., 0]], axis=-1)


def scene_coords(history_xy_m: np.ndarray, goal_xy_m: np.ndarray, decimals: int = 2) -> list[list[float]]:
    """The template's six coordinates [h1, h2, h3, h4, current, goal] in its frame, rounded, metres.

    `history_xy_m` [6, 2] is a sample's history (slot 5 = t, the origin), `goal_xy_m` [2] its goal, both in
    our robot frame at t. Negative zeros become 0.0 (so they print as 0.00).
    """
    hist = np.asarray(history_xy_m, dtype=np.float64)[list(PROMPT_SLOTS)]
    pts = to_template_xy(np.vstack([hist, np.asarray(goal_xy_m, dtype=np.float64)[None]]))
    return (np.round(pts, decimals) + 0.0).tolist()


def format_scene(coords: Sequence[Sequence[float]], decimals: int = 2) -> str:
    """`[[X, Y], ...]` with fixed decimals (`[[0.00, -2.41], ..., [1.10, 9.37]]`)."""
    def num(v: float) -> str:
        return f"{round(float(v), decimals) + 0.0:.{decimals}f}"

    return "[" + ", ".join("[" + ", ".join(num(v) for v in p) + "]" for p in coords) + "]"


def build_prompt(coords: Sequence[Sequence[float]], decimals: int = 2) -> str:
    """The full prompt text of one sample: the paper's template and the scene line (`scene_coords`)."""
    return PROMPT_TEMPLATE.format(scene=format_scene(coords, decimals))


@dataclass(frozen=True)
class Parsed:
    """A parsed answer: the CoT and decision when accepted, else the rejection reason."""

    cot: str | None = None
    decision: str | None = None
    reason: str | None = None

    @property
    def ok(self) -> bool:
        return self.reason is None


def parse_answer(text: str | None, finish_reason: str | None = None) -> Parsed:
    """Parse `[CoT]...[\\CoT][Decision]...[\\Decision]` strictly (module docstring's rules)."""
    parsed = _parse(text or "")
    if not parsed.ok and finish_reason == "length":
        return Parsed(reason="truncated")
    return parsed


def _parse(text: str) -> Parsed:
    body = text.strip()
    if not body:
        return Parsed(reason="empty_answer")
    counts = {m: body.count(m) for m in MARKERS}
    for marker, reason in zip(MARKERS, ("no_cot", "no_cot_end", "no_decision", "no_decision_end"), strict=True):
        if counts[marker] == 0:
            return Parsed(reason=reason)
    if any(n > 1 for n in counts.values()):
        return Parsed(reason="duplicate_block")
    a, b, c, d = (body.index(m) for m in MARKERS)
    if not a < b < c < d:
        return Parsed(reason="wrong_order")
    outside = body[:a] + body[b + len(COT_CLOSE):c] + body[d + len(DECISION_CLOSE):]
    if outside.strip():
        return Parsed(reason="extra_text")
    cot = body[a + len(COT_OPEN):b].strip()
    decision = body[c + len(DECISION_OPEN):d].strip()
    if not cot:
        return Parsed(reason="empty_cot")
    if not decision:
        return Parsed(reason="empty_decision")
    if decision not in ACTIONS:
        return Parsed(reason="unknown_action")
    return Parsed(cot=cot, decision=decision)


def action_of_displacement(dx_m: float, dy_m: float, stop_radius_m: float = 0.2) -> str:
    """One of `ACTIONS` for a robot-frame displacement (x forward, y left), by the module docstring's bins."""
    if math.hypot(dx_m, dy_m) < stop_radius_m:
        return STAY_STILL
    bearing = math.degrees(math.atan2(dy_m, dx_m))
    side = abs(bearing)
    if side <= STRAIGHT_DEG:
        return GO_STRAIGHT
    if side <= DIAGONAL_DEG:
        return FORWARD_LEFT if bearing > 0 else FORWARD_RIGHT
    if side <= SIDE_DEG:
        return MOVE_LEFT if bearing > 0 else MOVE_RIGHT
    return MOVE_BACKWARD


def implied_action(future_xy_m: np.ndarray, future_mask: np.ndarray | None = None, *, stop_radius_m: float = 0.2,
                   horizon: int = 5) -> str | None:
    """The action implied by true future waypoints [K, 2] (robot frame at t, metres; `future_mask` [K]
    true where valid): the furthest valid waypoint among the first `horizon`, binned. None if none is valid."""
    xy = np.asarray(future_xy_m, dtype=np.float64)[:horizon]
    mask = np.ones(len(xy), dtype=bool) if future_mask is None else np.asarray(future_mask, dtype=bool)[:horizon]
    valid = np.flatnonzero(mask)
    if valid.size == 0:
        return None
    dx, dy = xy[valid[-1]]
    return action_of_displacement(float(dx), float(dy), stop_radius_m)


def images_digest(jpegs: Sequence[bytes], digests: Sequence[bytes] | None = None) -> str:
    """sha256 over the images sent, in order: of each image's own sha256 digest, concatenated (pass
    `digests` where they are known already: neighbouring samples share four of their five images)."""
    h = hashlib.sha256()
    for d in digests if digests is not None else [hashlib.sha256(j).digest() for j in jpegs]:
        h.update(d)
    return h.hexdigest()
