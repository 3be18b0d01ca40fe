"""Logs in Foxglove (docs/foxglove.md), read with nothing but the `mcap` package and `json`:

- every channel is JSON with a JSON Schema that Foxglove's parser takes (the rules of its
  open-source `parseJsonSchema`: objects with `type` and `properties`, typed array items,
  base64 as the only `contentEncoding`), so each shows in Raw Messages and Plot as is;
- every message validates against the schema its channel declares, for the raw channels and
  for the taxel scene (`tacdex-log record --foxglove-scene`, `Recorder(foxglove_scene=hand)`);
- the `foxglove.*` schemas are Foxglove's published ones (every field of SceneEntity, its
  eight primitive lists among them, and of FrameTransforms), and every scene and transforms
  message validates against the published schema with each of its fields present;
- the scene draws each taxel where the hand's FK puts it, with the recorder's net force, and
  the transforms place every URDF link where the hand's FK does;
- the committed layout's panels name topics the logs have and fields that hold numbers.
"""
from __future__ import annotations

import base64
import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap import reader as mcap_reader

import tacdex
import tacdex_core
from test_driver_pty import HAND, finish, start_emulator, start_record, tacdex_log, wait_link

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "docs" / "foxglove" / "tacdex_layout.json"
SCENE, NET_FORCE, TRANSFORMS = "/foxglove/taxels", "/foxglove/net_force", "/foxglove/transforms"
T0, STEP, FRAMES = 1_700_000_000_000_000_000, 10_000_000, 30  # 100 Hz frames
hand = tacdex.load_hand()


# -- a JSON Schema validator for the keywords tacdex's schemas use (jsonschema is not in the
# pinned environment); a keyword it does not know fails, so nothing passes unchecked.
KEYWORDS = {"$schema", "title", "description", "$comment", "type", "properties", "required", "items",
            "enum", "const", "oneOf", "minimum", "maximum", "contentEncoding"}
TYPES = {"object": dict, "array": list, "string": str, "boolean": bool, "number": (int, float), "integer": int}


def validate(value, schema: dict, path: str = "$") -> None:
    unknown = set(schema) - KEYWORDS
    assert not unknown, f"{path}: schema keywords this validator does not check: {unknown}"
    if "oneOf" in schema:
        assert sum(is_valid(value, s) for s in schema["oneOf"]) == 1, f"{path}: {value!r} is not exactly one of oneOf"
    if "const" in schema:
        assert value == schema["const"], f"{path}: {value!r} != {schema['const']!r}"
    if "enum" in schema:
        assert value in schema["enum"], f"{path}: {value!r} not in {schema['enum']}"
    kind = schema.get("type")
    if kind is None:
        return
    # JSON's true/false are Python bools, which are also ints: only "boolean" takes them
    assert isinstance(value, TYPES[kind]) and (kind == "boolean") == isinstance(value, bool), \
        f"{path}: {value!r} is not {kind}"
    if kind in ("number", "integer"):
        assert value >= schema.get("minimum", value) and value <= schema.get("maximum", value), f"{path}: {value} out of range"
    if schema.get("contentEncoding") == "base64":
        base64.b64decode(value, validate=True)
    if kind == "object":
        missing = set(schema.get("required", ())) - set(value)
        assert not missing, f"{path}: missing {missing}"
        for key, item in value.items():
            if key in schema.get("properties", {}):
                validate(item, schema["properties"][key], f"{path}.{key}")
    if kind == "array":
        for i, item in enumerate(value):
            validate(item, schema["items"], f"{path}[{i}]")


def is_valid(value, schema: dict) -> bool:
    try:
        validate(value, schema)
    except AssertionError:
        return False
    return True


def test_the_validator_rejects():
    schema = {"type": "object", "properties": {"n": {"type": "integer", "minimum": 0}, "s": {"type": "string"}},
              "required": ["n"]}
    validate({"n": 3, "s": "x"}, schema)
    for bad in ({"s": "x"}, {"n": -1}, {"n": 1.5}, {"n": True}, {"n": 1, "s": 2}, []):
        assert not is_valid(bad, schema), bad
    assert not is_valid("x", {"type": "string", "pattern": "x"}), "unknown keywords fail"


def foxglove_parsable(schema: dict, path: str) -> None:
    """What Foxglove's JSON Schema parser accepts (else it shows no message of the channel)."""
    assert schema.get("type") == "object", f"{path}: Foxglove needs \"type\": \"object\""
    assert isinstance(schema.get("properties"), dict), f"{path}: an object without properties"
    for name, field in schema["properties"].items():
        here = f"{path}.{name}"
        if "oneOf" in field:
            assert all(isinstance(a.get("const"), (int, float)) for a in field["oneOf"]), here
            continue
        kind = field.get("type")
        if kind == "object":
            foxglove_parsable(field, here)
        elif kind == "array":
            items = field.get("items", {})
            assert items.get("type") in ("boolean", "string", "number", "integer", "object"), f"{here}: items {items}"
            if items["type"] == "object":
                foxglove_parsable(items, here)
            assert "contentEncoding" not in items, here
        else:
            assert kind in ("boolean", "string", "number", "integer"), f"{here}: type {kind!r}"
            assert field.get("contentEncoding") in (None, "base64"), here


# -- Foxglove's published JSON Schemas (github.com/foxglove/schemas, schemas/jsonschema), as
# facts written down here independently of the Rust schemas they check: each type's fields,
# by type name. A name of this table is a nested object of that type, [name] a list of
# them; ENUMS are Foxglove's integer enums (a oneOf of titled consts). The published files declare
# no `required`, but the type has every field (Foxglove's protobuf and ROS encodings of it
# have no optional ones), so `published` requires them all: a message that leaves a list
# out is not a whole Foxglove message.
POSE, COLOR, VECTOR3, POINT3 = "foxglove.Pose", "foxglove.Color", "foxglove.Vector3", "foxglove.Point3"
FOXGLOVE = {
    "time": {"sec": "uint", "nsec": "nsec"},
    "duration": {"sec": "integer", "nsec": "nsec"},
    VECTOR3: dict.fromkeys("xyz", "number"),
    POINT3: dict.fromkeys("xyz", "number"),
    "foxglove.Quaternion": dict.fromkeys("xyzw", "number"),
    COLOR: dict.fromkeys("rgba", "number"),
    POSE: {"position": VECTOR3, "orientation": "foxglove.Quaternion"},
    "foxglove.KeyValuePair": {"key": "string", "value": "string"},
    "foxglove.ArrowPrimitive": {"pose": POSE, "shaft_length": "number", "shaft_diameter": "number",
                                "head_length": "number", "head_diameter": "number", "color": COLOR},
    "foxglove.CubePrimitive": {"pose": POSE, "size": VECTOR3, "color": COLOR},
    "foxglove.SpherePrimitive": {"pose": POSE, "size": VECTOR3, "color": COLOR},
    "foxglove.CylinderPrimitive": {"pose": POSE, "size": VECTOR3, "bottom_scale": "number", "top_scale": "number",
                                   "color": COLOR},
    "foxglove.LinePrimitive": {"type": "foxglove.LineType", "pose": POSE, "thickness": "number",
                               "scale_invariant": "boolean", "points": [POINT3], "color": COLOR, "colors": [COLOR],
                               "indices": ["uint"]},
    "foxglove.TriangleListPrimitive": {"pose": POSE, "points": [POINT3], "color": COLOR, "colors": [COLOR],
                                       "indices": ["uint"]},
    "foxglove.TextPrimitive": {"pose": POSE, "billboard": "boolean", "font_size": "number", "scale_invariant": "boolean",
                               "color": COLOR, "text": "string"},
    "foxglove.ModelPrimitive": {"pose": POSE, "scale": VECTOR3, "color": COLOR, "override_color": "boolean",
                                "url": "string", "media_type": "string", "data": "base64"},
    "foxglove.SceneEntityDeletion": {"timestamp": "time", "type": "foxglove.SceneEntityDeletionType", "id": "string"},
    "foxglove.SceneEntity": {
        "timestamp": "time", "frame_id": "string", "id": "string", "lifetime": "duration", "frame_locked": "boolean",
        "metadata": ["foxglove.KeyValuePair"], "arrows": ["foxglove.ArrowPrimitive"], "cubes": ["foxglove.CubePrimitive"],
        "spheres": ["foxglove.SpherePrimitive"], "cylinders": ["foxglove.CylinderPrimitive"],
        "lines": ["foxglove.LinePrimitive"], "triangles": ["foxglove.TriangleListPrimitive"],
        "texts": ["foxglove.TextPrimitive"], "models": ["foxglove.ModelPrimitive"]},
    "foxglove.SceneUpdate": {"deletions": ["foxglove.SceneEntityDeletion"], "entities": ["foxglove.SceneEntity"]},
    "foxglove.FrameTransform": {"timestamp": "time", "parent_frame_id": "string", "child_frame_id": "string",
                                "translation": VECTOR3, "rotation": "foxglove.Quaternion"},
    "foxglove.FrameTransforms": {"transforms": ["foxglove.FrameTransform"]},
}
ENUMS = {"foxglove.LineType": ("LINE_STRIP", "LINE_LOOP", "LINE_LIST"),  # const = position
         "foxglove.SceneEntityDeletionType": ("MATCHING_ID", "ALL")}
LEAVES = {"number": {"type": "number"}, "string": {"type": "string"}, "boolean": {"type": "boolean"},
          "integer": {"type": "integer"}, "uint": {"type": "integer", "minimum": 0},
          "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
          "base64": {"type": "string", "contentEncoding": "base64"}}


def published(kind) -> dict:
    """The published JSON Schema of a type of FOXGLOVE (a list of it for [kind]), descriptions left out."""
    if isinstance(kind, list):
        return {"type": "array", "items": published(kind[0])}
    if kind in LEAVES:
        return dict(LEAVES[kind])
    if kind in ENUMS:
        return {"title": kind, "oneOf": [{"title": name, "const": c} for c, name in enumerate(ENUMS[kind])]}
    fields = FOXGLOVE[kind]
    return {"title": kind, "type": "object", "properties": {k: published(v) for k, v in fields.items()},
            "required": list(fields)}


def shape(schema: dict) -> dict:
    """A schema less what does not decide which messages it takes or how Foxglove reads
    them (descriptions, `$schema`, `$comment`, the order of `required`)."""
    out = {k: v for k, v in schema.items() if k in ("title", "type", "minimum", "maximum", "contentEncoding", "const")}
    if "properties" in schema:
        out["properties"] = {k: shape(v) for k, v in schema["properties"].items()}
    if "items" in schema:
        out["items"] = shape(schema["items"])
    if "required" in schema:
        out["required"] = sorted(schema["required"])
    if "oneOf" in schema:
        out["oneOf"] = [shape(o) for o in schema["oneOf"]]
    return out


def test_the_published_schemas_reject_what_the_old_scene_wrote():
    """The tables above are strict where it matters: an entity of only arrows and spheres
    (what the recorder used to write) is not a whole foxglove.SceneEntity."""
    entity = {"timestamp": {"sec": 0, "nsec": 0}, "frame_id": "palm", "id": "tip", "lifetime": {"sec": 0, "nsec": 0},
              "frame_locked": False, "metadata": [], "arrows": [], "spheres": []}
    assert not is_valid({"deletions": [], "entities": [entity]}, published("foxglove.SceneUpdate"))
    whole = {**entity, **{k: [] for k in ("cubes", "cylinders", "lines", "triangles", "texts", "models")}}
    validate({"deletions": [], "entities": [whole]}, published("foxglove.SceneUpdate"))
    bad_line = {"type": 3, "pose": {"position": {"x": 0, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
                "thickness": 1, "scale_invariant": False, "points": [], "color": {"r": 0, "g": 0, "b": 0, "a": 1},
                "colors": [], "indices": []}
    assert not is_valid(bad_line, published("foxglove.LinePrimitive")), "LineType is 0, 1 or 2"
    assert is_valid({**bad_line, "type": 2}, published("foxglove.LinePrimitive"))


def read_log(path: Path) -> tuple[dict, list]:
    """topic -> (schema name, schema), and every (topic, log_time, message) in file order."""
    channels, messages = {}, []
    with open(path, "rb") as f:
        for schema, channel, message in mcap_reader.make_reader(f).iter_messages(log_time_order=False):
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema", channel.topic
            channels[channel.topic] = (schema.name, json.loads(schema.data))
            messages.append((channel.topic, message.log_time, json.loads(message.data)))
    return channels, messages


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """Both ports of the shipped hand: `tacdex-log emulate` + `tacdex-log record --foxglove-scene`."""
    tmp = tmp_path_factory.mktemp("recorded")
    links = [tmp / "pax0", tmp / "pax1"]
    ems = [start_emulator(links[0], 200, 500, seed=1), start_emulator(links[1], 200, 500, seed=2)]
    for link in links:
        wait_link(link)
    out = tmp / "rec.mcap"
    rec = start_record(HAND, links, out, extra=["--foxglove-scene"])
    for e in ems:
        finish(e)
    rec.send_signal(2)
    finish(rec)
    return out


def frame_counts(i: int) -> np.ndarray:
    rng = np.random.default_rng(i)
    counts = np.stack([rng.integers(-128, 128, hand.num_taxels), rng.integers(-128, 128, hand.num_taxels),
                       rng.integers(0, 256, hand.num_taxels)], axis=1)
    return counts.astype(np.int16)


def frame_joints(i: int) -> np.ndarray:
    lo, hi = np.array(hand.joint_limits).T
    return lo + (hi - lo) * (0.5 + 0.4 * np.sin(0.3 * i + np.arange(hand.num_joints)))


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> Path:
    """A sim-like log through tacdex_core.Recorder: the whole hand, joints, actions, camera."""
    out = tmp_path_factory.mktemp("written") / "sim.mcap"
    with tacdex_core.Recorder(str(out), sensor_names=hand.sensor_names, sensor_taxels=hand.taxels_per_sensor,
                              foxglove_scene=hand) as rec:
        for i in range(FRAMES):
            t = T0 + i * STEP
            rec.write_tactile(None, frame_counts(i), t_ns=t)
            rec.write_joints(hand.joint_names, frame_joints(i).tolist(), t_ns=t)
            rec.write_action(frame_joints(i + 1).tolist(), t_ns=t)
            if i % 5 == 0:
                rec.write_image("diagonal", np.full((8, 8, 3), i, dtype=np.uint8), t_ns=t)
    return out


@pytest.mark.parametrize("log", ["recorded", "written"])
def test_every_message_validates_and_foxglove_parses_every_schema(log, request):
    channels, messages = read_log(request.getfixturevalue(log))
    expected = {f"/tactile/{s}" for s in hand.sensor_names} | {SCENE, NET_FORCE, TRANSFORMS}
    if log == "written":
        expected |= {"/joint_states", "/action", "/camera/diagonal"}
    assert expected <= set(channels), sorted(channels)
    names = {t: name for t, (name, _) in channels.items()}
    assert names[SCENE] == "foxglove.SceneUpdate" and names[NET_FORCE] == "tacdex.NetForce"
    assert names[TRANSFORMS] == "foxglove.FrameTransforms"
    assert {names[f"/tactile/{s}"] for s in hand.sensor_names} == {"tacdex.TactileBlock"}
    if log == "written":
        assert names["/camera/diagonal"] == "foxglove.CompressedImage"
    for topic, (name, schema) in channels.items():
        assert schema["title"] == name, topic
        foxglove_parsable(schema, topic)
    for topic, _t, message in messages:
        validate(message, channels[topic][1], topic)
    assert sum(topic == SCENE for topic, _, _ in messages) > 1
    assert sum(topic == TRANSFORMS for topic, _, _ in messages) == sum(topic == SCENE for topic, _, _ in messages)


@pytest.mark.parametrize("log", ["recorded", "written"])
def test_foxglove_messages_are_foxgloves_published_types(log, request):
    """Each foxglove.* channel declares Foxglove's published schema, and each of its messages
    validates against that schema, whole: SceneEntity's eight primitive lists in every entity."""
    channels, messages = read_log(request.getfixturevalue(log))
    foxglove = {t: name for t, (name, _) in channels.items() if name.startswith("foxglove.")}
    assert {SCENE, TRANSFORMS} <= set(foxglove), sorted(channels)
    for topic, name in foxglove.items():
        if name not in FOXGLOVE:
            continue  # foxglove.CompressedImage: its own check above
        assert shape(channels[topic][1]) == shape(published(name)), f"{topic}: not Foxglove's {name}"
    checked = set()
    for topic, _t, message in messages:
        if foxglove.get(topic) in FOXGLOVE:
            validate(message, published(foxglove[topic]), topic)
            checked.add(topic)
    assert checked >= {SCENE, TRANSFORMS}


def scene_check(messages, joints_at, counts_at) -> int:
    """Each scene against tactile_core: taxels where featurize puts them, the net force its
    sensor forces; returns the scenes checked."""
    scale = np.asarray(hand.newtons_per_count, dtype=float)
    per_taxel = np.repeat(np.arange(hand.num_sensors), hand.taxels_per_sensor)
    forces = {t: m for topic, t, m in messages if topic == NET_FORCE}
    checked = 0
    for topic, t, m in messages:
        if topic != SCENE:
            continue
        q, counts = joints_at(t), counts_at(t)
        f = hand.featurize(q[None], counts[None], keys=["taxel_xyz", "sensor_net_force"])
        entities = m["entities"]
        assert [e["id"] for e in entities] == hand.sensor_names
        assert {e["frame_id"] for e in entities} == {hand.base_link}
        spheres = [s for e in entities for s in e["spheres"]]
        xyz = np.array([[s["pose"]["position"][a] for a in "xyz"] for s in spheres])
        np.testing.assert_allclose(xyz, f["taxel_xyz"][0], atol=1e-6)
        size = np.array([s["size"]["x"] for s in spheres])
        normal = counts[:, 2] * scale[per_taxel]
        assert size[np.argmax(normal)] == size.max() and size[np.argmin(normal)] == size.min()
        net = forces[t]
        sensor_force = f["sensor_net_force"][0] * (np.asarray(hand.force_divisor) * scale)[:, None]
        got = np.array([[s["force"][a] for a in "xyz"] for s in net["sensors"]])
        np.testing.assert_allclose(got, sensor_force, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose([net["net"][a] for a in "xyz"], sensor_force.sum(axis=0), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose([s["normal"] for s in net["sensors"]],
                                   np.bincount(per_taxel, weights=normal), rtol=1e-9, atol=1e-9)
        assert net["units"] == "N"
        checked += 1
    times = [t for topic, t, _ in messages if topic == SCENE]
    assert np.all(np.diff(times) >= 1e9 / 30 - 1), "at most 30 scenes per second of log time"
    return checked


def quaternion_matrix(q: dict) -> np.ndarray:
    x, y, z, w = (q[a] for a in "xyzw")
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def transforms_check(messages, joints_at) -> int:
    """Each transforms message against the robot's FK: one transform per URDF joint (parent
    link -> child link, as the URDF has them), stamped as its scene, and composed from the
    root they put every link where `Robot.link_poses` does in the base frame; returns the
    messages checked."""
    robot = hand.robot
    links, parents = list(robot.link_names), robot.link_parents
    scenes = {t for topic, t, _ in messages if topic == SCENE}
    checked = 0
    for topic, t, m in messages:
        if topic != TRANSFORMS:
            continue
        assert t in scenes, "a transforms message goes with a scene"
        local = {}
        for tf in m["transforms"]:
            assert tf["timestamp"] == {"sec": t // 10**9, "nsec": t % 10**9}
            child = tf["child_frame_id"]
            assert child not in local, f"{child} placed twice"
            assert tf["parent_frame_id"] == parents[links.index(child)], child
            pose = np.eye(4)
            pose[:3, :3] = quaternion_matrix(tf["rotation"])
            pose[:3, 3] = [tf["translation"][a] for a in "xyz"]
            local[child] = (tf["parent_frame_id"], pose)
        assert set(local) == set(links) - {robot.root_link}
        in_root = {robot.root_link: np.eye(4)}

        def place(link):
            if link not in in_root:
                parent, pose = local[link]
                in_root[link] = place(parent) @ pose
            return in_root[link]

        base = np.linalg.inv(place(hand.base_link))
        got = np.stack([base @ place(link) for link in links])
        index = {name: i for i, name in enumerate(robot.joint_names)}
        q = np.zeros(robot.num_dof)
        for j, name in enumerate(hand.joint_names):
            q[index[name]] = joints_at(t)[j]
        np.testing.assert_allclose(got, robot.link_poses(q, base=hand.base_link), atol=1e-7)
        checked += 1
    return checked


def test_the_written_scene_draws_each_frame_as_the_hands_fk_does(written):
    _, messages = read_log(written)
    frame = lambda t: (t - T0) // STEP  # noqa: E731
    n = scene_check(messages, lambda t: frame_joints(frame(t)), lambda t: frame_counts(frame(t)))
    # 100 Hz frames drawn at <= 30 Hz: every 4th frame
    assert n == len(range(0, FRAMES, 4))
    assert transforms_check(messages, lambda t: frame_joints(frame(t))) == n


def test_the_recorded_scene_is_drawn_at_zero_joints(recorded):
    _, messages = read_log(recorded)
    latest: dict[str, np.ndarray] = {}
    at: dict[int, np.ndarray] = {}
    for topic, t, m in messages:  # the blocks a scene drew: the latest of each sensor before it
        if topic.startswith("/tactile/"):
            latest[m["sensor"]] = np.asarray(m["counts"], dtype=np.int16).reshape(-1, 3)
        elif topic == SCENE:
            zero = np.zeros((hand.num_taxels, 3), dtype=np.int16)
            at[t] = np.concatenate([latest.get(s, zero[:k]) for s, k in zip(hand.sensor_names, hand.taxels_per_sensor)])
    n = scene_check(messages, lambda t: np.zeros(hand.num_joints), lambda t: at[t])
    assert n > 1
    assert transforms_check(messages, lambda t: np.zeros(hand.num_joints)) == n


TOKEN = re.compile(r'\.(\w+)|\[(\d+|:)\]|\{(\w+)==("[^"]*"|-?[\d.]+)\}')


def evaluate(path: str, messages_by_topic: dict) -> list:
    """The values a Foxglove message path (the subset the layout uses) takes over a log."""
    topic = max((t for t in messages_by_topic if path.startswith(t) and path[len(t):len(t) + 1] in ("", ".", "[", "{")),
                key=len, default=None)
    assert topic is not None, f"{path}: no such topic in the log"
    rest, out = path[len(topic):], []
    for message in messages_by_topic[topic]:
        values, pos = [message], 0
        while pos < len(rest):
            m = TOKEN.match(rest, pos)
            assert m, f"{path}: cannot read {rest[pos:]!r}"
            field, index, key, literal = m.groups()
            if field:
                values = [v[field] for v in values if isinstance(v, dict) and field in v]
            elif index == ":":
                values = [x for v in values for x in v]
            elif index:
                values = [v[int(index)] for v in values if len(v) > int(index)]
            else:
                values = [v for v in values if v.get(key) == json.loads(literal)]
            pos = m.end()
        out += values
    return out


def panels(tree) -> set[str]:
    return {tree} if isinstance(tree, str) else panels(tree["first"]) | panels(tree["second"])


def test_the_layout_shows_the_scene_and_plots_numbers(written):
    layout = json.loads(LAYOUT.read_text())
    config = layout["configById"]
    assert panels(layout["layout"]) == set(config)
    channels, messages = read_log(written)
    by_topic: dict[str, list] = {}
    for topic, _t, m in messages:
        by_topic.setdefault(topic, []).append(m)
    three_d = config["3D!taxels"]
    assert three_d["followTf"] == hand.base_link
    assert {channels[t][0] for t, s in three_d["topics"].items() if s["visible"]} == \
        {"foxglove.SceneUpdate", "foxglove.FrameTransforms"}
    # the frames are drawn (the axes of each link and the line to its parent)
    assert three_d["scene"]["transforms"]["visible"] is True
    assert channels[config["Image!camera"]["imageMode"]["imageTopic"]][0] == "foxglove.CompressedImage"
    assert config["RawMessages!net_force"]["topicPath"] in channels
    plots = [p for k, c in config.items() if k.startswith("Plot!") for p in c["paths"]]
    assert {p["value"].split(".")[0] for p in plots} == {NET_FORCE, "/joint_states"}
    for p in plots:
        values = evaluate(p["value"], by_topic)
        assert values and all(isinstance(v, (int, float)) for v in values), p["value"]
    joints = [p for p in plots if p["value"].startswith("/joint_states")]
    assert [p["label"] for p in joints] == [f"joint {n}" for n in hand.joint_names]


def test_scene_options_are_checked(tmp_path):
    with pytest.raises(ValueError, match="scene rate"):
        tacdex_core.Recorder(str(tmp_path / "a.mcap"), foxglove_scene=hand, scene_hz=0.0)
    # the CLI: scene flags need --foxglove-scene; the scene needs the description's URDF
    base = [*tacdex_log(), "record", "--port", str(tmp_path / "none"), "--out", str(tmp_path / "b.mcap")]
    r = subprocess.run([*base, "--hand", str(HAND), "--scene-hz", "10"], capture_output=True, text=True)
    assert r.returncode == 2 and "--foxglove-scene" in r.stderr
    lost = tmp_path / "hand.toml"
    lost.write_text(HAND.read_text().replace('urdf = "leap_paxini.urdf"', 'urdf = "missing.urdf"'))
    r = subprocess.run([*base, "--hand", str(lost), "--foxglove-scene"], capture_output=True, text=True)
    assert r.returncode == 1 and "URDF" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
