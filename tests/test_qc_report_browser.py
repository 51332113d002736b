"""The HTML report in headless Chromium: every figure decodes and the table has one row per case.

Chromium comes from Debian (`apt-get install chromium`); the fixture installs it when it is
missing and apt is usable (root), and skips with the reason otherwise. No Python package is
needed: the page is loaded with `chromium --headless --dump-dom`, after a small probe script
(added to a copy of the report, never to the report itself) has written what the browser saw
into the DOM.
"""

import os
import re
import shutil
import subprocess

import pytest

from test_qc_summary import FAST, build_cohort

from heartmodel.qc.summary import write_cohort_summary

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage"]
PROBE = """<script>
window.addEventListener("load", () => {
  const images = [...document.images];
  document.body.setAttribute("data-probe-images", images.map(i => i.complete ? i.naturalWidth : -1).join(","));
  document.body.setAttribute("data-probe-rows", document.querySelectorAll("#summary tbody tr").length);
});
</script></body>"""


def find_chromium():
    return next((path for name in ("chromium", "chromium-browser", "google-chrome")
                 if (path := shutil.which(name))), None)


@pytest.fixture(scope="session")
def chromium():
    binary = find_chromium()
    if binary:
        return binary
    if not shutil.which("apt-get") or os.geteuid() != 0:
        pytest.skip("chromium is not installed and apt-get (as root) is not available to install it")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    try:
        subprocess.run(["apt-get", "update", "-qq"], check=True, capture_output=True, timeout=600, env=env)
        subprocess.run(["apt-get", "install", "-y", "-qq", "chromium"], check=True, capture_output=True,
                       timeout=900, env=env)
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"could not install chromium with apt-get: {exc}")
    binary = find_chromium()
    if not binary:
        pytest.skip("apt-get install chromium did not provide a chromium binary")
    return binary


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("browser")
    cases, problems = build_cohort(root)
    write_cohort_summary(root / "results", cases, problems, logs_dir=root / "logs", params=FAST)
    return root / "results" / "report.html", len(cases) + len(problems)


def browse(chromium, url, tmp_path, *extra, timeout=120):
    profile = tmp_path / "chromium-profile"
    profile.mkdir(exist_ok=True)
    return subprocess.run([chromium, *FLAGS, f"--user-data-dir={profile}", "--virtual-time-budget=10000",
                           *extra, url], capture_output=True, text=True, encoding="utf-8", errors="replace",
                           timeout=timeout)


def test_every_figure_renders_and_every_case_has_a_row(chromium, report, tmp_path):
    page, n_cases = report
    probed = tmp_path / "probed.html"
    html = page.read_text(encoding="utf-8")
    assert html.count("</body>") == 1
    probed.write_text(html.replace("</body>", PROBE), encoding="utf-8")
    proc = browse(chromium, probed.as_uri(), tmp_path, "--dump-dom")
    assert proc.returncode == 0, proc.stderr[-2000:]
    body = re.search(r"<body([^>]*)>", proc.stdout)
    assert body, proc.stdout[:500]
    widths = re.search(r'data-probe-images="([^"]*)"', body.group(1)).group(1).split(",")
    rows = int(re.search(r'data-probe-rows="(\d+)"', body.group(1)).group(1))
    assert len(widths) == html.count("<img ") and len(widths) >= 7
    assert all(int(w) > 0 for w in widths), widths          # every PNG decoded (naturalWidth > 0)
    assert rows == n_cases


def test_screenshot_is_not_blank(chromium, report, tmp_path):
    page, _ = report
    shot = tmp_path / "report.png"
    proc = browse(chromium, page.as_uri(), tmp_path, f"--screenshot={shot}", "--window-size=1280,1600")
    assert proc.returncode == 0 and shot.exists(), proc.stderr[-2000:]
    import matplotlib.image

    pixels = matplotlib.image.imread(str(shot))
    assert pixels.shape[0] >= 1000 and pixels[..., :3].std() > 0.05     # text, badges and figures drawn
