"""The README's snippets, as a newcomer would run them on one machine: shared support of
tests/test_readme.py.

`snippets` reads every fenced block of README.md with the heading it sits under; `Localized`
turns a line of one into what runs on this machine, changing only what the README says a
reader changes: the LAN addresses (192.168.S.10 is site or machine S) and the fixed port 7447
become 127.0.0.1 and a free port per site, and a mission gets fewer ticks. Nothing else of a
command is changed.
"""

from __future__ import annotations

import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path

from coopsense.protocol.bus import free_tcp_endpoint

README = Path(__file__).resolve().parents[1] / "README.md"
_BLOCK = re.compile(r"^(?P<heading>#+ [^\n]*)$|^```(?P<lang>\w*)\n(?P<body>.*?)^```$", re.M | re.S)
_SITE = re.compile(r"^#\s*(?:machine|site)\s+(?P<site>\d+)")
_LAN = re.compile(r"192\.168\.(?P<site>\d+)\.10(?::7447)?")
_LOCAL = re.compile(r"\b(?:0\.0\.0\.0|127\.0\.0\.1):7447\b")


@dataclass(frozen=True)
class Snippet:
    """A fenced block of the README: the heading it is under (without its #s), its index
    among that heading's blocks, its language and its text."""

    heading: str
    index: int
    lang: str
    body: str

    @property
    def key(self) -> tuple[str, int]:
        return self.heading, self.index


def snippets(path: Path = README) -> list[Snippet]:
    """Every fenced block of the README, in order."""
    found: list[Snippet] = []
    heading, index = "", 0
    for m in _BLOCK.finditer(path.read_text()):
        if m["heading"]:
            heading, index = m["heading"].lstrip("#").strip(), 0
            continue
        found.append(Snippet(heading, index, m["lang"], m["body"]))
        index += 1
    return found


@dataclass
class Localized:
    """The lines of a snippet made to run here: each site's own port (made on first use),
    fewer ticks (`ticks`). A comment line `# machine S ...` or `# site S ...` says on which
    site the lines after it run: there, 0.0.0.0:7447 and 127.0.0.1:7447 are that site's
    router, and 192.168.S.10 is site S's wherever it is named."""

    ticks: int
    ports: dict[int, int] = field(default_factory=dict)
    site: int = 1

    def port(self, site: int) -> int:
        if site not in self.ports:
            self.ports[site] = int(free_tcp_endpoint().rsplit(":", 1)[1])
        return self.ports[site]

    def line(self, text: str) -> list[str] | None:
        """The words of a command line as it runs here (shell comments dropped), or None for
        a line that is only a comment or blank (one naming a site moves to that site)."""
        stripped = text.strip()
        if (site := _SITE.match(stripped)) is not None:
            self.site = int(site["site"])
        if not stripped or stripped.startswith("#"):
            return None
        here = _LOCAL.sub(lambda _: f"127.0.0.1:{self.port(self.site)}", stripped)
        here = _LAN.sub(self._lan, here)
        here = re.sub(r"--ticks \d+", f"--ticks {self.ticks}", here)
        return shlex.split(here, comments=True)

    def _lan(self, match: re.Match[str]) -> str:
        address = "127.0.0.1"
        return f"{address}:{self.port(int(match['site']))}" if ":" in match[0] else address

    def text(self, body: str) -> str:
        """A TOML or Python snippet with its ticks made fewer (`ticks = N`, `"ticks": N`)."""
        body = re.sub(r"^ticks = \d+$", f"ticks = {self.ticks}", body, flags=re.M)
        return re.sub(r'"ticks": \d+', f'"ticks": {self.ticks}', body)
