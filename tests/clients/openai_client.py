"""The official OpenAI Python client against `lightplanner serve-llm`.

Run by tests/all/clients (which starts the server with SmolLM2-135M and passes its base URL in
LIGHTPLANNER_BASE_URL and the model's name in LIGHTPLANNER_MODEL). Each check raises on failure;
the script exits non-zero naming the check. No check is skipped: a missing package is a failure.
"""

import json
import os
import sys
import traceback

import urllib.error
import urllib.request
import jsonschema
import openai
from openai import OpenAI

BASE_URL = os.environ["LIGHTPLANNER_BASE_URL"]
MODEL = os.environ["LIGHTPLANNER_MODEL"]
client = OpenAI(base_url=BASE_URL, api_key=os.environ.get("LIGHTPLANNER_TOKEN", "unused"), max_retries=0)

PICK = {
    "type": "object",
    "properties": {
        "object": {"type": "string", "description": "what to pick, e.g. 'red block'"},
        "box": {"type": "array", "items": {"type": "integer"}, "minItems": 4, "maxItems": 4},
    },
    "required": ["object", "box"],
    "additionalProperties": False,
}
WEATHER = {
    "type": "object",
    "properties": {"city": {"type": "string"}, "unit": {"enum": ["celsius", "fahrenheit"]}},
    "required": ["city", "unit"],
    "additionalProperties": False,
}
TOOLS = [
    {"type": "function", "function": {"name": "pick", "description": "Pick an object up.", "parameters": PICK}},
    {"type": "function", "function": {"name": "get_weather", "description": "The weather.", "parameters": WEATHER}},
]
SCHEMAS = {"pick": PICK, "get_weather": WEATHER}
USER = [{"role": "user", "content": "Pick up the red block; the camera saw it at box [10, 20, 60, 80]."}]


def models_lists_the_served_model():
    ids = [m.id for m in client.models.list().data]
    assert ids == [MODEL], ids


def plain_chat_answers_text_with_usage():
    r = client.chat.completions.create(
        model=MODEL, messages=[{"role": "user", "content": "Name three colours."}], max_tokens=16, temperature=0
    )
    choice = r.choices[0]
    assert choice.message.role == "assistant"
    assert choice.message.content, r
    assert choice.finish_reason in ("stop", "length"), choice.finish_reason
    assert r.usage.prompt_tokens > 0 and 0 < r.usage.completion_tokens <= 16, r.usage
    assert r.usage.total_tokens == r.usage.prompt_tokens + r.usage.completion_tokens


def streamed_chat_is_the_same_text():
    # Each request goes after the same other one, so the server's KV cache holds the same
    # prefix for both (a greedy reply can differ in a near-tie between a cached and a computed
    # prefix: the arithmetic is not batch-invariant).
    other = [{"role": "user", "content": "Name three colours."}]
    messages = [{"role": "user", "content": "Say hello to the robot."}]
    client.chat.completions.create(model="default", messages=other, max_tokens=4, temperature=0)
    stream = client.chat.completions.create(
        model="default",
        messages=messages,
        max_tokens=20,
        temperature=0,
        stream=True,
        stream_options={"include_usage": True},
    )
    chunks = list(stream)
    client.chat.completions.create(model="default", messages=other, max_tokens=4, temperature=0)
    whole = client.chat.completions.create(model="default", messages=messages, max_tokens=20, temperature=0)
    text, finish, usage = "", None, None
    for chunk in chunks:
        if chunk.usage is not None:
            usage = chunk.usage
        for choice in chunk.choices:
            text += choice.delta.content or ""
            finish = choice.finish_reason or finish
    assert len(chunks) >= 3, len(chunks)
    assert text == whole.choices[0].message.content, (text, whole.choices[0].message.content)
    assert finish == whole.choices[0].finish_reason, finish
    assert usage is not None and usage.completion_tokens == whole.usage.completion_tokens, usage


def check_call(name, arguments):
    assert name in SCHEMAS, name
    value = json.loads(arguments)
    jsonschema.validate(value, SCHEMAS[name])
    return value


def a_named_tool_call_parses_and_validates():
    r = client.chat.completions.create(
        model=MODEL,
        messages=USER,
        tools=TOOLS,
        tool_choice={"type": "function", "function": {"name": "pick"}},
        temperature=0,
        max_tokens=96,
    )
    choice = r.choices[0]
    assert choice.finish_reason == "tool_calls", choice
    calls = choice.message.tool_calls
    assert len(calls) == 1 and calls[0].type == "function" and calls[0].id, calls
    assert calls[0].function.name == "pick", calls[0]
    check_call("pick", calls[0].function.arguments)


def a_required_call_streams_its_arguments():
    stream = client.chat.completions.create(
        model=MODEL,
        messages=[{"role": "user", "content": "What is the weather in Paris, in celsius?"}],
        tools=TOOLS,
        tool_choice="required",
        temperature=0,
        max_tokens=96,
        stream=True,
    )
    name, arguments, fragments, finish = "", "", 0, None
    for chunk in stream:
        for choice in chunk.choices:
            for call in choice.delta.tool_calls or []:
                assert call.index == 0, call
                name += call.function.name or ""
                if call.function.arguments:
                    fragments += 1
                    arguments += call.function.arguments
            finish = choice.finish_reason or finish
    assert finish == "tool_calls", finish
    assert fragments >= 1, fragments
    check_call(name, arguments)


def a_call_in_the_history_renders_and_the_chat_goes_on():
    messages = USER + [
        {
            "role": "assistant",
            "content": None,
            "tool_calls": [
                {
                    "id": "call_1",
                    "type": "function",
                    "function": {"name": "pick", "arguments": json.dumps({"object": "red block", "box": [10, 20, 60, 80]})},
                }
            ],
        },
        {"role": "tool", "tool_call_id": "call_1", "content": json.dumps({"status": "success"})},
    ]
    r = client.chat.completions.create(
        model=MODEL, messages=messages, tools=TOOLS, tool_choice="none", temperature=0, max_tokens=24
    )
    assert r.choices[0].message.tool_calls in (None, []), r.choices[0].message
    assert r.choices[0].finish_reason in ("stop", "length")


def json_schema_format_answers_valid_json():
    schema = {
        "type": "object",
        "properties": {"colour": {"enum": ["red", "green", "blue"]}, "count": {"type": "integer", "minimum": 0}},
        "required": ["colour", "count"],
        "additionalProperties": False,
    }
    r = client.chat.completions.create(
        model=MODEL,
        messages=[{"role": "user", "content": "How many red blocks are there? There are two."}],
        response_format={"type": "json_schema", "json_schema": {"name": "answer", "schema": schema, "strict": True}},
        temperature=0,
        max_tokens=64,
    )
    assert r.choices[0].finish_reason == "stop", r.choices[0]
    jsonschema.validate(json.loads(r.choices[0].message.content), schema)


def errors_have_openai_shape_and_the_server_keeps_serving():
    try:
        client.chat.completions.create(model=MODEL, messages=USER, n=2)
        raise AssertionError("n=2 was accepted")
    except openai.BadRequestError as e:
        assert e.status_code == 400, e
        assert e.body["param"] == "n" and e.body["type"] == "invalid_request_error", e.body
    try:
        client.chat.completions.create(model="no-such-model", messages=USER)
        raise AssertionError("an unknown model was accepted")
    except openai.NotFoundError as e:
        assert e.body["code"] == "model_not_found", e.body
    bad_tool = [{"type": "function", "function": {"name": "x", "parameters": {"type": "object", "properties": 3}}}]
    try:
        client.chat.completions.create(model=MODEL, messages=USER, tools=bad_tool)
        raise AssertionError("a tool with a broken schema was accepted")
    except openai.BadRequestError as e:
        assert e.body["param"].startswith("tools"), e.body
    long = [{"role": "user", "content": "block " * 20000}]
    try:
        client.chat.completions.create(model=MODEL, messages=long, max_tokens=8)
        raise AssertionError("a prompt longer than the context was accepted")
    except openai.BadRequestError as e:
        assert e.body["code"] == "context_length_exceeded", e.body
    raw = urllib.request.Request(
        f"{BASE_URL}/chat/completions", data=b"{not json", headers={"Content-Type": "application/json"}, method="POST"
    )
    try:
        urllib.request.urlopen(raw, timeout=30)
        raise AssertionError("a malformed body was accepted")
    except urllib.error.HTTPError as e:
        body = json.loads(e.read())
        assert e.code == 400 and body["error"]["type"] == "invalid_request_error", body
    models_lists_the_served_model()


CHECKS = [
    models_lists_the_served_model,
    plain_chat_answers_text_with_usage,
    streamed_chat_is_the_same_text,
    a_named_tool_call_parses_and_validates,
    a_required_call_streams_its_arguments,
    a_call_in_the_history_renders_and_the_chat_goes_on,
    json_schema_format_answers_valid_json,
    errors_have_openai_shape_and_the_server_keeps_serving,
]

if __name__ == "__main__":
    print(f"openai {openai.__version__} against {BASE_URL}")
    failed = []
    for check in CHECKS:
        try:
            check()
            print(f"ok   {check.__name__}")
        except Exception:
            failed.append(check.__name__)
            print(f"FAIL {check.__name__}\n{traceback.format_exc()}")
    if failed:
        print(f"{len(failed)} of {len(CHECKS)} checks failed: {', '.join(failed)}")
        sys.exit(1)
    print(f"all {len(CHECKS)} checks passed")
