"""What every page must see at once: whether current may flow, and what has gone wrong.

Two blocks at the top of the control panel, in every open page (viser shares the GUI
between browsers): the **badge** (ARMED, DISARMED, E-STOP, FAULTED, NO LOOP) in a colour
that cannot be mistaken, and the **banner**, which lists every problem standing now: a
dead loop process, a loop that stopped answering (its readings are stale), a loop that
stopped or faulted, a supervisor trip, and a backend switch or restart that failed. Each
line stays while its cause does: it is recomputed from the loop's status a few times a
second (:class:`~rwp_twin.dashboard.publisher.Publisher`), and a failed switch stays until
a later switch succeeds. The Arm button's colour follows: green when arming would do
something, grey when it would not (already armed, latched E-STOP, no loop), with the
reason as its hint.
"""

from __future__ import annotations

import html
from dataclasses import dataclass

import viser

from rwp_twin.dashboard.link import LoopStatus

BADGE_COLOURS = {
    "ARMED": ("#c62828", "#ffffff"),
    "DISARMED": ("#546e7a", "#ffffff"),
    "E-STOP": ("#000000", "#ff5252"),
    "FAULTED": ("#e65100", "#ffffff"),
    "NO LOOP": ("#000000", "#ffffff"),
}
"""Badge text → (background, text colour)."""
ARM_WILL_WORK = "green"
ARM_IS_IDLE = "gray"


@dataclass(frozen=True)
class Health:
    """What the badge and banner show for one status."""

    badge: str
    """One of :data:`BADGE_COLOURS`."""
    badge_detail: str
    """What the badge means in a few words."""
    problems: tuple[str, ...]
    """Every problem standing now, one sentence each (empty: all well)."""
    arm_useful: bool
    """Whether clicking Arm would do something."""
    arm_hint: str
    """Why (the Arm button's hint)."""


def assess(status: LoopStatus, alarm: str = "") -> Health:
    """The badge, problems and Arm state for ``status``; ``alarm`` is a standing failure
    the status cannot show (a switch that failed), '' if none."""
    problems: list[str] = []
    if alarm:
        problems.append(alarm)
    reachable = status.connected
    if not reachable:
        if status.state == "dead":
            problems.append(f"The loop process has died ({status.detail}): nothing the page "
                            "shows is live, and no command reaches the plant.")
        elif status.state == "unreachable":
            problems.append(f"The loop cannot be reached ({status.detail}): the readings "
                            "shown are stale.")
        else:
            problems.append(f"The loop does not answer (state {status.state}; "
                            f"{status.detail}): the readings shown are stale.")
    elif status.state != "running":
        problems.append(f"The loop is {status.state}.")
    if status.fault:
        problems.append(f"The supervisor tripped: {status.fault}. It stays disarmed until "
                        "armed again.")
    if not reachable:
        badge, detail = "NO LOOP", "the twin commands nothing"
        arm_useful, hint = False, "no loop answers: arming would not reach it"
    elif status.mode == "armed":
        badge, detail = "ARMED", "current may flow"
        arm_useful, hint = False, "already armed"
    elif status.mode == "e-stop":
        badge, detail = "E-STOP", "latched: Reset releases it"
        arm_useful, hint = False, "E-STOP is latched: Reset first"
    elif status.mode == "faulted":
        badge, detail = "FAULTED", "zero current"
        arm_useful, hint = True, "arm again after the fault"
    else:
        badge, detail = "DISARMED", "zero current"
        arm_useful, hint = True, "arm: the controller's current flows"
    return Health(badge, detail, tuple(problems), arm_useful, hint)


def badge_html(health: Health) -> str:
    """The badge as one HTML block."""
    background, colour = BADGE_COLOURS[health.badge]
    return (f'<div data-rwp="badge" data-state="{health.badge}" style="background:{background};'
            f"color:{colour};font-weight:800;font-size:1.35em;text-align:center;"
            f'padding:6px 8px;border-radius:6px;letter-spacing:0.04em">'
            f"{html.escape(health.badge)} "
            f'<span style="font-weight:500;font-size:0.7em">— '
            f"{html.escape(health.badge_detail)}</span></div>")


def banner_html(problems: tuple[str, ...]) -> str:
    """The banner listing ``problems`` ('' when there are none)."""
    if not problems:
        return ""
    items = "".join(f"<li>{html.escape(p)}</li>" for p in problems)
    return ('<div data-rwp="banner" role="alert" style="background:#b71c1c;color:#ffffff;'
            'padding:6px 10px;border-radius:6px;margin-top:4px;font-size:0.95em">'
            f'<b>⚠ Problem{"s" if len(problems) > 1 else ""}:</b>'
            f'<ul style="margin:2px 0 0 1.1em;padding:0">{items}</ul></div>')


class HealthView:
    """The badge and banner at the top of the control panel; :meth:`show` redraws them."""

    def __init__(self, gui: viser.GuiApi) -> None:
        self.badge = gui.add_html(badge_html(assess(LoopStatus(connected=True, backend="sim"))))
        self.banner = gui.add_html("", visible=False)
        self.health: Health | None = None

    def show(self, status: LoopStatus, alarm: str,
             arm_button: viser.GuiButtonHandle | None) -> None:
        """Redraw for ``status`` (only what changed reaches the browsers)."""
        health = assess(status, alarm)
        if health == self.health:
            return
        self.health = health
        self.badge.content = badge_html(health)
        self.banner.content = banner_html(health.problems)
        self.banner.visible = bool(health.problems)
        if arm_button is not None:
            arm_button.color = ARM_WILL_WORK if health.arm_useful else ARM_IS_IDLE
            arm_button.hint = health.arm_hint
