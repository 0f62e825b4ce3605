"""The labelling page in a real headless browser (Chromium through chromedriver, Selenium):
scrub with the keyboard, split, relabel and move a boundary, save with ctrl+s, reload, and find
the person's labels on the page and on disk; an automatic relabel then keeps them."""
import shutil
import threading
from pathlib import Path

import pytest

from label_fixtures import auto_labels, frame, write_recording
from sil_common import labels as L
from sil_tools.label_server import make_server

CHROMIUM, CHROMEDRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")
INSTALL = "apt-get install -y chromium chromium-driver"

if not (CHROMIUM.is_file() and CHROMEDRIVER.is_file()):
    pytest.skip(f"needs Chromium and chromedriver ({CHROMIUM}, {CHROMEDRIVER}): install them "
                f"with `{INSTALL}`", allow_module_level=True)
webdriver = pytest.importorskip("selenium.webdriver", reason="needs selenium "
                                "(`.venv/bin/pip install -r requirements.txt`)")
from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1280,1000")


@pytest.fixture
def browser(tmp_path):
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for f in FLAGS:
        opts.add_argument(f)
    opts.add_argument(f"--user-data-dir={tmp_path / 'chromium-profile'}")
    drv = webdriver.Chrome(options=opts,
                           service=webdriver.ChromeService(executable_path=str(CHROMEDRIVER)))
    drv.set_page_load_timeout(30)
    try:
        yield drv
    finally:
        drv.quit()


@pytest.fixture
def server(tmp_path):
    folder = tmp_path / "recordings"
    folder.mkdir()
    p = write_recording(folder / "ep1.mcap", 30, task="C")
    L.save(L.labels_path(p), auto_labels("ep1.mcap", 30, "5_,10H,10C,5#"))
    write_recording(folder / "ep2.mcap", 8, task=None)
    srv = make_server(folder, "127.0.0.1", 0)
    threading.Thread(target=srv.serve_forever, args=(0.05,), daemon=True).start()
    try:
        yield folder, f"http://127.0.0.1:{srv.server_address[1]}"
    finally:
        srv.shutdown()
        srv.server_close()


def keys(drv, *seq, mod=None):
    a = ActionChains(drv)
    if mod:
        a.key_down(mod)
    for k in seq:
        a.send_keys(k)
    if mod:
        a.key_up(mod)
    a.perform()


def wait_ready(drv):
    WebDriverWait(drv, 20).until(
        lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-ready") == "1")


def shown(drv, k):
    """Wait until the canvas shows frame k, and return the pixel colour it shows."""
    c = drv.find_element(By.ID, "frame")
    WebDriverWait(drv, 10).until(lambda d: c.get_attribute("data-frame") == str(k))
    return drv.execute_script(
        "return Array.from(document.getElementById('frame').getContext('2d')"
        ".getImageData(200, 200, 1, 1).data.slice(0, 3));")


def timeline(drv):
    return [(int(e.get_attribute("data-start")), int(e.get_attribute("data-end")),
             e.get_attribute("data-symbol"), e.get_attribute("data-by"))
            for e in drv.find_elements(By.CSS_SELECTOR, "#timeline .seg")]


def text(drv, id_):
    return drv.find_element(By.ID, id_).text


def test_keyboard_labelling_is_saved_by_person_and_survives_reload_and_relabel(browser,
                                                                              server):
    folder, url = server
    drv = browser
    drv.get(url + "/#rec=ep1.mcap")
    wait_ready(drv)
    assert shown(drv, 0) == list(frame(0)[0, 0])
    assert timeline(drv) == [(0, 5, "_", "auto"), (5, 15, "H", "auto"), (15, 25, "C", "auto"),
                             (25, 30, "#", "auto")]
    assert "approach ball" in drv.find_element(By.ID, "legend").text
    # Scrub: two single frames, then ten.
    keys(drv, Keys.ARROW_RIGHT, Keys.ARROW_RIGHT)
    keys(drv, Keys.ARROW_RIGHT, mod=Keys.SHIFT)
    assert shown(drv, 12) == list(frame(12)[0, 0])
    assert text(drv, "frame-info").startswith("frame 12 / 29, t = 1.20 s")
    # Split H at 12 and make the new part C; undo a stray key on the way.
    keys(drv, "s", "c")
    keys(drv, "a")
    keys(drv, "z", mod=Keys.CONTROL)
    assert text(drv, "seg-info") == "segment [12, 15) C (move ball into cup) by person"
    # Move the C | # boundary from 25 to frame 27 (frame 27 then starts the # segment).
    keys(drv, Keys.ARROW_RIGHT, mod=Keys.SHIFT)
    keys(drv, Keys.ARROW_RIGHT, Keys.ARROW_RIGHT, Keys.ARROW_RIGHT, Keys.ARROW_RIGHT,
         Keys.ARROW_RIGHT)
    shown(drv, 27)
    keys(drv, "[")
    assert timeline(drv) == [(0, 5, "_", "auto"), (5, 12, "H", "auto"), (12, 15, "C", "person"),
                             (15, 27, "C", "person"), (27, 30, "#", "person")]
    assert text(drv, "dirty") == "unsaved changes"
    keys(drv, "s", mod=Keys.CONTROL)
    WebDriverWait(drv, 10).until(lambda d: "saved ep1.labels.json" in text(d, "message"))
    assert "18 of 30 frames by person" in text(drv, "message") and text(drv, "dirty") == ""

    saved = L.load(folder / "ep1.labels.json")
    want = [(0, 5, "_", "auto"), (5, 12, "H", "auto"), (12, 27, "C", "person"),
            (27, 30, "#", "person")]
    assert [(s.start, s.end, s.symbol, s.by) for s in saved.segments] == want

    drv.refresh()
    wait_ready(drv)
    assert shown(drv, 27) == list(frame(27)[0, 0])     # the same recording and frame
    assert timeline(drv) == want
    assert len(drv.find_elements(By.CSS_SELECTOR, "#timeline .seg.person")) == 2

    relabelled = L.merge_auto(L.load(folder / "ep1.labels.json"),
                              auto_labels("ep1.mcap", 30, "8_,8H,10C,4#"))
    assert relabelled.per_frame() == list("_" * 8 + "H" * 4 + "C" * 15 + "#" * 3)
    assert relabelled.sources() == ["auto"] * 12 + ["person"] * 18

    # The file changes behind the page: the save is refused, the error is on the page.
    L.save(folder / "ep1.labels.json", relabelled)
    before = (folder / "ep1.labels.json").read_bytes()
    keys(drv, "h")
    keys(drv, "s", mod=Keys.CONTROL)
    WebDriverWait(drv, 10).until(lambda d: "not saved" in text(d, "message"))
    msg = drv.find_element(By.ID, "message")
    assert "changed on disk" in msg.text and "error" in msg.get_attribute("class")
    assert (folder / "ep1.labels.json").read_bytes() == before


def test_unlabelled_recording_asks_for_the_task_before_saving(browser, server):
    folder, url = server
    drv = browser
    drv.get(url + "/#rec=ep2.mcap")
    wait_ready(drv)
    assert "not labelled yet" in text(drv, "message")
    assert timeline(drv) == [(0, 8, "_", "auto")]
    # Space plays at the camera rate and stops on the last frame.
    keys(drv, " ")
    assert text(drv, "play") == "pause"
    assert shown(drv, 7) == list(frame(7)[0, 0])
    WebDriverWait(drv, 5).until(lambda d: text(d, "play") == "play")
    keys(drv, "s", mod=Keys.CONTROL)
    WebDriverWait(drv, 10).until(lambda d: "choose the recording's task" in text(d, "message"))
    assert not (folder / "ep2.labels.json").exists()
    drv.execute_script("const s = document.getElementById('task'); s.value = 'BLOCKS';"
                       "s.dispatchEvent(new Event('change'));")
    keys(drv, Keys.END)
    keys(drv, "s", "r")          # the last frame: red moves
    keys(drv, "s", mod=Keys.CONTROL)
    WebDriverWait(drv, 10).until(lambda d: "saved ep2.labels.json" in text(d, "message"))
    saved = L.load(folder / "ep2.labels.json")
    assert saved.task == "BLOCKS" and saved.per_frame() == list("_______R")
    assert saved.sources() == ["auto"] * 7 + ["person"]
