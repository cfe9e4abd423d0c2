"""The console of `lightplanner serve` in a real browser: headless Chromium (Debian's `chromium`)
driven by Playwright (pinned in requirements.txt), run by tests/all/cli/console.rs against
`serve --model scripted --token TOKEN` on a copy of the packs.

    python3 console_test.py --url URL --token TOKEN --manifest PACK_TOML --screenshot PNG

A wrong token shows no data; the right one shows the robot. A shipped task runs to its end with
its reasoning, actions and outcomes in order and the detection picture holding as many boxes as
the detection returned. With approval on, a declined action's outcome says so, and a stop while
an approval is pending ends the run with the arm home. A pack edited on disk shows up in the
reload log. Prints "all N checks passed".
"""

import argparse
import json
import os
import urllib.request
from pathlib import Path

from checks import CHECKS, check
from playwright.sync_api import expect, sync_playwright

TIMEOUT_MS = 60_000


def api(url, token, path):
    request = urllib.request.Request(url + path, headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(request, timeout=10) as response:
        return response.read().decode()


def trace(url, token, task):
    return [json.loads(line) for line in api(url, token, f"/tasks/{task}/trace").splitlines() if line]


def run_to_end(page):
    expect(page.locator("#run-state")).to_have_text("done", timeout=TIMEOUT_MS)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--url", required=True)
    parser.add_argument("--token", required=True)
    parser.add_argument("--manifest", type=Path, required=True)
    parser.add_argument("--screenshot", type=Path, required=True)
    args = parser.parse_args()
    chromium = os.environ.get("LIGHTPLANNER_CHROMIUM", "/usr/bin/chromium")
    if not Path(chromium).exists():
        check("Chromium is installed", False, f"{chromium} is missing: apt-get install chromium")

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium, headless=True,
                                             args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"])
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        errors = []
        page.on("pageerror", lambda error: errors.append(str(error)))
        page.goto(args.url + "/")

        # A wrong token: asked again, no data shown.
        expect(page.locator("#login")).to_be_visible(timeout=TIMEOUT_MS)
        page.fill("#token", "not-the-token")
        page.click("#login-form button")
        expect(page.locator("#login-error")).to_have_text("wrong token", timeout=TIMEOUT_MS)
        check("a wrong token gets no data", page.locator("#console").is_hidden()
              and page.locator("#robot-name").inner_text() == "" and page.locator("#skills details").count() == 0)

        page.fill("#token", args.token)
        page.click("#login-form button")
        expect(page.locator("#robot-name")).to_have_text("ur3-tabletop", timeout=TIMEOUT_MS)
        expect(page.locator("#packs")).to_contain_text("tabletop@0.1.0")
        check("the robot, its packs and skills are shown", page.locator("#skills summary", has_text="pick").count() == 1
              and "arm" in page.locator("#grants").inner_text())

        # A shipped task to its end.
        page.select_option("#task-name", "pick-largest-block")
        page.click("#submit button[type=submit]")
        run_to_end(page)
        task = int(page.locator("#run-id").inner_text())
        events = trace(args.url, args.token, task)
        actions = [e["action"]["name"] for e in events if e["event"] == "action" and e.get("action")]
        shown = [a.split(" ")[1] for a in page.locator("#steps .action").all_inner_texts() if a.startswith("→")]
        check("the actions appear in order", shown == actions and actions[0] == "2dDetection", (shown, actions))
        reasoning = page.locator("#steps .reasoning").all_inner_texts()
        replies = [e["text"] for e in events if e["event"] == "model_output"]
        check("each step shows its reasoning", [r.strip() for r in reasoning] == [r.strip() for r in replies],
              (reasoning, replies))
        detected = next(e for e in events if e["event"] == "outcome" and e["outcome"]["skill"] == "2dDetection")
        picture = page.locator(f"#steps li[data-step='{detected['step']}'] img")
        expect(picture).to_be_visible(timeout=TIMEOUT_MS)
        boxes = len(detected["outcome"]["result"])
        check("the detection picture has as many boxes as were returned",
              picture.get_attribute("data-boxes") == str(boxes) and boxes > 0
              and page.evaluate("(img) => img.naturalWidth", picture.element_handle()) == 640, boxes)
        expect(page.locator("#result")).to_contain_text("Goal reached")
        check("the final result is shown", True)

        # Approval: decline the first motion, then stop while the next one waits.
        page.check("#approve")
        page.click("#submit button[type=submit]")
        expect(page.locator("#approval")).to_be_visible(timeout=TIMEOUT_MS)
        expect(page.locator("#steps li img")).to_have_count(1, timeout=TIMEOUT_MS)
        page.screenshot(path=str(args.screenshot), full_page=True)
        page.click("#approve-no")
        declined = page.locator("#steps .outcome", has_text="declined")
        expect(declined).to_have_count(1, timeout=TIMEOUT_MS)
        check("a declined action's outcome says so", True)
        expect(page.locator("#approval")).to_be_visible(timeout=TIMEOUT_MS)
        page.click("#stop")
        run_to_end(page)
        expect(page.locator("#result")).to_contain_text("stopped")
        expect(page.locator("#holding")).to_contain_text("the arm is home")
        check("stop while an approval is pending ends the run with the arm home",
              page.locator("#holding").get_attribute("data-home") == "true")

        # A pack swapped on disk: the reload log shows it.
        text = args.manifest.read_text()
        args.manifest.write_text(text.replace('version = "0.1.0"', 'version = "0.2.0"'))
        expect(page.locator("#packs")).to_contain_text("tabletop@0.2.0", timeout=TIMEOUT_MS)
        expect(page.locator("#reload-log")).to_contain_text("swapped", timeout=TIMEOUT_MS)
        check("a pack swapped on disk shows in the reload log", True)

        rows = page.locator("#history tbody tr")
        expect(rows).to_have_count(2, timeout=TIMEOUT_MS)
        check("past tasks are listed with their result", "goal reached" in rows.nth(1).inner_text())
        check("the page raised no script error", not errors, errors)
        browser.close()
    print(f"all {len(CHECKS)} checks passed")


main()
