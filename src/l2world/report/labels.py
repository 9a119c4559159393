"""What the page calls runs and evaluation sets. The maze demo writes ``demo-maze.json`` beside
its results (``eval.findings.read_roles``): which run and which set plays which role. Figures
and tables then call them by role (many, few, short; unseen, seen-many, seen-few), and a
legend gives the names. Without that file (cart-pole, a user's own runs) every name stays as
it is."""

from __future__ import annotations

import textwrap
from dataclasses import dataclass, field

RUN_ABOUT = {"many": "many mazes, long trajectories",
             "few": "a few mazes, long trajectories",
             "short": "the many mazes, short trajectories (the same frames)",
             "plain": "the ablation: many, without the plan's levers (the recall head)"}
SET_ABOUT = {"unseen": "new mazes", "seen-many": "the many set's mazes",
             "seen-few": "the few set's mazes",
             "homogeneous": "mazes alike in all but topology"}
TITLE_WIDTH = 34  # characters per line of a panel title (4.6-inch panels at 12 pt)


def wrap_title(text: str, width: int = TITLE_WIDTH) -> str:
    """A panel title on lines of at most ``width`` characters (long set names would run into
    the next panel's title); breaks at spaces and hyphens."""
    return textwrap.fill(text, width)


@dataclass(frozen=True)
class Labels:
    runs: dict = field(default_factory=dict)  # run name -> role, in the roles' order
    sets: dict = field(default_factory=dict)  # evaluation set name -> role, likewise

    def run(self, name: str) -> str:
        role = self.runs.get(name)
        return name if role is None else role if role == name else f"{role} ({name})"

    def set(self, name: str) -> str:
        return self.sets.get(name, name)

    def set_title(self, name: str) -> str | None:
        """A panel title for a set that has a role ("unseen: new mazes"), else None."""
        role = self.sets.get(name)
        return None if role is None else f"{role}: {SET_ABOUT.get(role, name)}"

    def order(self, names, by: str) -> list:
        """``names`` with those that have a role first, in the roles' order."""
        known = list(getattr(self, by))
        return sorted(dict.fromkeys(names),
                      key=lambda n: known.index(n) if n in known else len(known))

    def sets_line(self, names) -> str:
        """"unseen = eval-unseen-...; seen-few = ..." for the sets among ``names``."""
        return "; ".join(f"{self.sets[n]} = {n}" for n in self.order(names, "sets")
                         if n in self.sets)

    def legend(self, train_sets: dict) -> list[str]:
        """Markdown: a table of every role, what it is and its name; ``train_sets`` {run name:
        its training set}."""
        if not (self.runs or self.sets):
            return []
        rows = [f"| run | {role} | {RUN_ABOUT.get(role, '')} | `{run}`, trained on "
                f"`{train_sets.get(run, '?')}` |" for run, role in self.runs.items()]
        rows += [f"| evaluation set | {role} | {SET_ABOUT.get(role, '')} | `{name}` |"
                 for name, role in self.sets.items()]
        return ["Legend: the runs and evaluation sets by role (`demo-maze.json`).", "",
                "| | role | what | name |", "|---|---|---|---|", *rows, ""]


def labels_of(roles: dict | None) -> Labels:
    """The labels of ``demo-maze.json``'s roles ({"runs": {role: run}, "eval_sets": {role:
    set}}); an empty Labels (names unchanged) for None."""
    if not roles:
        return Labels()
    return Labels({run: role for role, run in roles.get("runs", {}).items()},
                  {name: role for role, name in roles.get("eval_sets", {}).items()})
