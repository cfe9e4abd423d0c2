"""The official MCP Python SDK (`mcp`, pinned in requirements.txt) as a client of
`lightplanner mcp`, run by tests/all/cli/mcp.rs over stdio and over streamable HTTP.

    python3 mcp_client.py stdio --bin BIN --robot PROFILE [--manifest PACK_TOML]
    python3 mcp_client.py http --url URL [--token TOKEN] [--manifest PACK_TOML] [--refused WORD]

It lists the tools (each skill's schema as its inputSchema), calls a detection, calls `pick`
with a made-up box (a tool error, the world unchanged) and without its box (a schema error),
then with the detected box (the world changes), reads the camera and world resources, times
LIGHTPLANNER_MCP_CALLS detection round trips (default 100; every one must succeed) and, given
a pack manifest to edit, waits for the tool-list-changed notification of the reload. With
--refused WORD the good pick must be a tool error saying WORD, with nothing moved (the operator
declined it under --approve: "declined"; a planner task holds the robot: "busy"). With --token, a request without it must get 401 first. Prints "all N checks passed" and one "round trips:" JSON line.
"""

import argparse
import asyncio
import base64
import json
import os
import statistics
import time
import urllib.error
import urllib.request
from pathlib import Path

import httpx2
from checks import CHECKS, check
from mcp import Client, StdioServerParameters

REPO = Path(__file__).resolve().parents[2]


def without_annotations(schema):
    """A schema without the host's `x-` keys: what the planner's LLM sees."""
    if isinstance(schema, dict):
        return {k: without_annotations(v) for k, v in schema.items() if not k.startswith("x-")}
    if isinstance(schema, list):
        return [without_annotations(v) for v in schema]
    return schema


def text_of(result):
    return " ".join(getattr(c, "text", "") for c in result.content)


async def world(client):
    read = await client.read_resource("robot://world.json")
    return json.loads(read.contents[0].text)


async def exercise(client, refused):
    tools = {t.name: t for t in (await client.list_tools()).tools}
    shipped = without_annotations(json.loads((REPO / "schemas/skills/pick.json").read_text())["parameters"])
    check("tools/list has the skills", {"2dDetection", "pick", "put", "taskFinish"} <= tools.keys(), sorted(tools))
    check("pick's inputSchema is the skill's schema", tools["pick"].input_schema == shipped, tools["pick"].input_schema)
    check("a detection is read-only, pick is not", tools["2dDetection"].annotations.read_only_hint is True
          and tools["pick"].annotations.read_only_hint is False, tools["pick"].annotations)

    before = await world(client)
    detected = await client.call_tool("2dDetection", {"object": "red block"})
    outcome = detected.structured_content
    check("a detection succeeds with boxes", not detected.is_error and outcome["status"] == "success"
          and outcome["result"], outcome)
    box = outcome["result"][0]["box"]

    made_up = await client.call_tool("pick", {"object": "red block", "box": [1, 1, 21, 21]})
    check("a made-up box is a tool error naming the rule", made_up.is_error
          and "is no detected box" in text_of(made_up) and made_up.structured_content["executed"] is False,
          text_of(made_up))
    check("... and nothing moved", await world(client) == before)

    no_box = await client.call_tool("pick", {"object": "red block"})
    check("a call breaking the schema is a tool error naming the field", no_box.is_error
          and "box" in text_of(no_box) and no_box.structured_content["cause"] == "invalid-args", text_of(no_box))

    try:
        await client.call_tool("fly", {})
        check("an unknown tool is a protocol error", False, "it was answered")
    except Exception as error:  # the SDK raises McpError for a JSON-RPC error
        check("an unknown tool is a protocol error", "fly" in str(error), str(error))

    picked = await client.call_tool("pick", {"object": "red block", "box": box})
    after = await world(client)
    if refused:
        check(f"the motion is refused ({refused})", picked.is_error and refused in text_of(picked)
              and picked.structured_content["executed"] is False, text_of(picked))
        check("... and nothing moved", after["held"] is None, after["held"])
    else:
        check("pick with the detected box succeeds", not picked.is_error, text_of(picked))
        check("... and the gripper holds the red block", after["held"] is not None and after != before, after["held"])

    camera = await client.read_resource("robot://camera.png")
    png = base64.b64decode(camera.contents[0].blob)
    check("the camera resource is a PNG", camera.contents[0].mime_type == "image/png"
          and png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 1000, len(png))

    calls = int(os.environ.get("LIGHTPLANNER_MCP_CALLS", "100"))
    times, failures = [], 0
    for _ in range(calls):
        start = time.perf_counter()
        result = await client.call_tool("2dDetection", {"object": "blue block"})
        times.append((time.perf_counter() - start) * 1000)
        failures += bool(result.is_error)
    check(f"{calls} detection round trips without a failure", failures == 0, f"{failures} failed")
    times.sort()
    p99 = times[min(len(times) - 1, int(0.99 * len(times)))]
    print("round trips: " + json.dumps({"calls": calls, "failures": failures,
                                        "median_ms": round(statistics.median(times), 2), "p99_ms": round(p99, 2)}))


async def reload_notifies(client, manifest):
    async with client.listen(tools_list_changed=True) as subscription:
        text = manifest.read_text()
        manifest.write_text(text.replace('version = "0.1.0"', 'version = "0.2.0"'))

        async def first_event():
            async for event in subscription:
                return event

        event = await asyncio.wait_for(first_event(), timeout=30)
        check("a pack reload notifies that the tool list changed", event is not None, event)
    tools = {t.name for t in (await client.list_tools()).tools}
    check("... and the tools are listed again", "pick" in tools, sorted(tools))


class Bearer(httpx2.Auth):
    """`Authorization: Bearer TOKEN` on every request."""

    def __init__(self, token):
        self.token = token

    def auth_flow(self, request):
        request.headers["Authorization"] = f"Bearer {self.token}"
        yield request


def status_of(url, headers):
    """The HTTP status of a tools/list POST with `headers`."""
    body = json.dumps({"jsonrpc": "2.0", "id": 1, "method": "tools/list"}).encode()
    request = urllib.request.Request(url, data=body, method="POST", headers={
        "Content-Type": "application/json", "Accept": "application/json, text/event-stream", **headers})
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return response.status
    except urllib.error.HTTPError as error:
        return error.code


async def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("transport", choices=["stdio", "http"])
    parser.add_argument("--bin")
    parser.add_argument("--robot")
    parser.add_argument("--url")
    parser.add_argument("--token")
    parser.add_argument("--manifest", type=Path)
    parser.add_argument("--refused")
    args = parser.parse_args()
    auth = None
    if args.transport == "stdio":
        server = StdioServerParameters(command=args.bin, args=["mcp", "--robot", args.robot])
    else:
        server = args.url
        check("a request from a foreign web page is refused",
              status_of(server, {"Origin": "http://evil.example"}) == 403)
        if args.token:
            check("a request without the token is refused", status_of(server, {}) == 401)
            auth = Bearer(args.token)
    async with Client(server, cache=None, auth=auth) as client:
        await exercise(client, args.refused)
        if args.manifest is not None:
            await reload_notifies(client, args.manifest)
    print(f"all {len(CHECKS)} checks passed")


asyncio.run(main())
