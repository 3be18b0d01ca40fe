//! JSON Schemas of what the Foxglove topics carry.
//!
//! `foxglove.SceneUpdate` and `foxglove.FrameTransforms` follow Foxglove's published JSON
//! Schemas (github.com/foxglove/schemas, schemas/jsonschema: SceneUpdate, SceneEntity and
//! every primitive it lists, FrameTransforms, FrameTransform, Pose, Vector3, Point3,
//! Quaternion, Color, KeyValuePair, time, duration): the same schema names, field names,
//! types, enums and descriptions, nested inline. Foxglove recognises a message by that name
//! and decodes it as its own type, so no field is of our making, and none of theirs is left
//! out: a SceneEntity lists all eight primitive arrays (arrows, cubes, spheres, cylinders,
//! lines, triangles, texts, models) though tacdex draws only arrows and spheres, and every
//! entity written carries all eight, empty where unused. The published files declare no
//! `required`; ours require every field, because every field is always written (Foxglove's
//! other encodings of these types have no optional fields either).
//!
//! Every object here has `"type": "object"` and `"properties"`, and every array typed
//! `items` with no nested arrays: what Foxglove's JSON Schema parser accepts (it rejects
//! a schema otherwise and shows no message of the channel).
use std::sync::OnceLock;

use serde_json::{json, Map, Value};

fn number(description: &str) -> Value {
    json!({ "type": "number", "description": description })
}

fn boolean(description: &str) -> Value {
    json!({ "type": "boolean", "description": description })
}

fn string(description: &str) -> Value {
    json!({ "type": "string", "description": description })
}

/// A Foxglove message type: its fields, every one required (see the module comment).
fn message(title: &str, description: &str, fields: Vec<(&str, Value)>) -> Value {
    let required: Vec<&str> = fields.iter().map(|(name, _)| *name).collect();
    let properties: Map<String, Value> = fields.into_iter().map(|(name, v)| (name.to_string(), v)).collect();
    json!({ "title": title, "description": description, "type": "object", "properties": properties, "required": required })
}

fn vector3(description: &str) -> Value {
    message(
        "foxglove.Vector3",
        description,
        vec![("x", number("x coordinate length")), ("y", number("y coordinate length")), ("z", number("z coordinate length"))],
    )
}

fn point3(description: &str) -> Value {
    message(
        "foxglove.Point3",
        description,
        vec![("x", number("x coordinate position")), ("y", number("y coordinate position")), ("z", number("z coordinate position"))],
    )
}

fn quaternion(description: &str) -> Value {
    message(
        "foxglove.Quaternion",
        description,
        vec![("x", number("x value")), ("y", number("y value")), ("z", number("z value")), ("w", number("w value"))],
    )
}

fn pose(description: &str) -> Value {
    message(
        "foxglove.Pose",
        description,
        vec![
            ("position", vector3("Point denoting position in 3D space")),
            ("orientation", quaternion("Quaternion denoting orientation in 3D space")),
        ],
    )
}

fn color(description: &str) -> Value {
    message(
        "foxglove.Color",
        description,
        vec![
            ("r", number("Red value between 0 and 1")),
            ("g", number("Green value between 0 and 1")),
            ("b", number("Blue value between 0 and 1")),
            ("a", number("Alpha value between 0 and 1")),
        ],
    )
}

/// Foxglove's `time`; tacdex's own channels use the same `{sec, nsec}` object.
pub(crate) fn time(description: &str) -> Value {
    json!({
        "type": "object",
        "title": "time",
        "properties": {
            "sec": { "type": "integer", "minimum": 0 },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
        },
        "required": ["sec", "nsec"],
        "description": description
    })
}

fn duration(description: &str) -> Value {
    json!({
        "type": "object",
        "title": "duration",
        "properties": {
            "sec": { "type": "integer" },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
        },
        "required": ["sec", "nsec"],
        "description": description
    })
}

fn list(items: Value, description: &str) -> Value {
    json!({ "type": "array", "items": items, "description": description })
}

/// An enum as Foxglove writes one: a `oneOf` of titled integer constants.
fn one_of(title: &str, description: &str, options: &[(&str, u32, &str)]) -> Value {
    let options: Vec<Value> =
        options.iter().map(|(name, value, about)| json!({ "title": name, "const": value, "description": about })).collect();
    json!({ "title": title, "description": description, "oneOf": options })
}

fn key_value_pair() -> Value {
    message("foxglove.KeyValuePair", "A key with its associated value", vec![("key", string("Key")), ("value", string("Value"))])
}

fn arrow_primitive() -> Value {
    message(
        "foxglove.ArrowPrimitive",
        "A primitive representing an arrow",
        vec![
            ("pose", pose("Position of the arrow's tail and orientation of the arrow. Identity orientation means the arrow points in the +x direction.")),
            ("shaft_length", number("Length of the arrow shaft")),
            ("shaft_diameter", number("Diameter of the arrow shaft")),
            ("head_length", number("Length of the arrow head")),
            ("head_diameter", number("Diameter of the arrow head")),
            ("color", color("Color of the arrow")),
        ],
    )
}

fn cube_primitive() -> Value {
    message(
        "foxglove.CubePrimitive",
        "A primitive representing a cube or rectangular prism",
        vec![
            ("pose", pose("Position of the center of the cube and orientation of the cube")),
            ("size", vector3("Size of the cube along each axis")),
            ("color", color("Color of the cube")),
        ],
    )
}

fn sphere_primitive() -> Value {
    message(
        "foxglove.SpherePrimitive",
        "A primitive representing a sphere or ellipsoid",
        vec![
            ("pose", pose("Position of the center of the sphere and orientation of the sphere")),
            ("size", vector3("Size (diameter) of the sphere along each axis")),
            ("color", color("Color of the sphere")),
        ],
    )
}

fn cylinder_primitive() -> Value {
    message(
        "foxglove.CylinderPrimitive",
        "A primitive representing a cylinder, elliptic cylinder, or truncated cone",
        vec![
            ("pose", pose("Position of the center of the cylinder and orientation of the cylinder. The flat face(s) are perpendicular to the z-axis.")),
            ("size", vector3("Size of the cylinder's bounding box")),
            ("bottom_scale", number("0-1, ratio of the diameter of the cylinder's bottom face (min z) to the bottom of the bounding box")),
            ("top_scale", number("0-1, ratio of the diameter of the cylinder's top face (max z) to the top of the bounding box")),
            ("color", color("Color of the cylinder")),
        ],
    )
}

const INDICES: &str = "Indices into the `points` and `colors` attribute arrays, which can be used to avoid duplicating attribute data.\n\nIf omitted or empty, indexing will not be used. This default behavior is equivalent to specifying [0, 1, ..., N-1] for the indices (where N is the number of `points` provided).";

fn indices() -> Value {
    list(json!({ "type": "integer", "minimum": 0 }), INDICES)
}

fn line_primitive() -> Value {
    let line_type = one_of(
        "foxglove.LineType",
        "Drawing primitive to use for lines",
        &[
            ("LINE_STRIP", 0, "Connected line segments: 0-1, 1-2, ..., (n-1)-n"),
            ("LINE_LOOP", 1, "Closed polygon: 0-1, 1-2, ..., (n-1)-n, n-0"),
            ("LINE_LIST", 2, "Individual line segments: 0-1, 2-3, 4-5, ..."),
        ],
    );
    message(
        "foxglove.LinePrimitive",
        "A primitive representing a series of points connected by lines",
        vec![
            ("type", line_type),
            ("pose", pose("Origin of lines relative to reference frame")),
            ("thickness", number("Line thickness")),
            ("scale_invariant", boolean("Indicates whether `thickness` is a fixed size in screen pixels (true), or specified in world coordinates and scales with distance from the camera (false)")),
            ("points", list(point3("A point representing a position in 3D space"), "Points along the line")),
            ("color", color("Solid color to use for the whole line. One of `color` or `colors` must be provided.")),
            ("colors", list(color("A color in RGBA format"), "Per-point colors (if specified, must have the same length as `points`). One of `color` or `colors` must be provided.")),
            ("indices", indices()),
        ],
    )
}

fn triangle_list_primitive() -> Value {
    message(
        "foxglove.TriangleListPrimitive",
        "A primitive representing a set of triangles or a surface tiled by triangles",
        vec![
            ("pose", pose("Origin of triangles relative to reference frame")),
            ("points", list(point3("A point representing a position in 3D space"), "Vertices to use for triangles, interpreted as a list of triples (0-1-2, 3-4-5, ...)")),
            ("color", color("Solid color to use for the whole shape. One of `color` or `colors` must be provided.")),
            ("colors", list(color("A color in RGBA format"), "Per-vertex colors (if specified, must have the same length as `points`). One of `color` or `colors` must be provided.")),
            ("indices", indices()),
        ],
    )
}

fn text_primitive() -> Value {
    message(
        "foxglove.TextPrimitive",
        "A primitive representing a text label",
        vec![
            ("pose", pose("Position of the center of the text box and orientation of the text. Identity orientation means the text is oriented in the xy-plane and flows from -x to +x.")),
            ("billboard", boolean("Whether the text should respect `pose.orientation` (false) or always face the camera (true)")),
            ("font_size", number("Font size (height of one line of text)")),
            ("scale_invariant", boolean("Indicates whether `font_size` is a fixed size in screen pixels (true), or specified in world coordinates and scales with distance from the camera (false)")),
            ("color", color("Color of the text")),
            ("text", string("Text")),
        ],
    )
}

fn model_primitive() -> Value {
    message(
        "foxglove.ModelPrimitive",
        "A primitive representing a 3D model file loaded from an external URL or embedded data",
        vec![
            ("pose", pose("Origin of model relative to reference frame")),
            ("scale", vector3("Scale factor to apply to the model along each axis")),
            ("color", color("Solid color to use for the whole model if `override_color` is true.")),
            ("override_color", boolean("Whether to use the color specified in `color` instead of any materials embedded in the original model.")),
            ("url", string("URL pointing to model file. One of `url` or `data` should be provided.")),
            ("media_type", string("[Media type](https://developer.mozilla.org/en-US/docs/Web/HTTP/Basics_of_HTTP/MIME_types) of embedded model (e.g. `model/gltf-binary`). Required if `data` is provided instead of `url`. Overrides the inferred media type if `url` is provided.")),
            ("data", json!({ "type": "string", "contentEncoding": "base64", "description": "Embedded model. One of `url` or `data` should be provided. If `data` is provided, `media_type` must be set to indicate the type of the data." })),
        ],
    )
}

fn scene_entity_deletion() -> Value {
    let kind = one_of(
        "foxglove.SceneEntityDeletionType",
        "Type of deletion action to perform",
        &[
            ("MATCHING_ID", 0, "Delete the existing entity on the same topic that has the provided `id`"),
            ("ALL", 1, "Delete all existing entities on the same topic"),
        ],
    );
    message(
        "foxglove.SceneEntityDeletion",
        "Command to remove previously published entities",
        vec![
            ("timestamp", time("Timestamp of the deletion. Only matching entities earlier than this timestamp will be deleted.")),
            ("type", kind),
            ("id", string("Identifier which must match if `type` is `MATCHING_ID`.")),
        ],
    )
}

fn scene_entity() -> Value {
    message(
        "foxglove.SceneEntity",
        "A visual element in a 3D scene. An entity may be composed of multiple primitives which all share the same frame of reference.",
        vec![
            ("timestamp", time("Timestamp of the entity")),
            ("frame_id", string("Frame of reference")),
            ("id", string("Identifier for the entity. A entity will replace any prior entity on the same topic with the same `id`.")),
            ("lifetime", duration("Length of time (relative to `timestamp`) after which the entity should be automatically removed. Zero value indicates the entity should remain visible until it is replaced or deleted.")),
            ("frame_locked", boolean("Whether the entity should keep its location in the fixed frame (false) or follow the frame specified in `frame_id` as it moves relative to the fixed frame (true)")),
            ("metadata", list(key_value_pair(), "Additional user-provided metadata associated with the entity. Keys must be unique.")),
            ("arrows", list(arrow_primitive(), "Arrow primitives")),
            ("cubes", list(cube_primitive(), "Cube primitives")),
            ("spheres", list(sphere_primitive(), "Sphere primitives")),
            ("cylinders", list(cylinder_primitive(), "Cylinder primitives")),
            ("lines", list(line_primitive(), "Line primitives")),
            ("triangles", list(triangle_list_primitive(), "Triangle list primitives")),
            ("texts", list(text_primitive(), "Text primitives")),
            ("models", list(model_primitive(), "Model primitives")),
        ],
    )
}

/// The schema record's text of a top-level message.
fn schema_text(mut schema: Value) -> String {
    schema["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
    schema.to_string()
}

/// `foxglove.SceneUpdate`, as the schema record's text.
pub fn scene_update() -> &'static str {
    static TEXT: OnceLock<String> = OnceLock::new();
    TEXT.get_or_init(|| {
        schema_text(message(
            "foxglove.SceneUpdate",
            "An update to the entities displayed in a 3D scene",
            vec![
                ("deletions", list(scene_entity_deletion(), "Scene entities to delete")),
                ("entities", list(scene_entity(), "Scene entities to add or replace")),
            ],
        ))
    })
}

fn frame_transform() -> Value {
    message(
        "foxglove.FrameTransform",
        "A transform between two reference frames in 3D space",
        vec![
            ("timestamp", time("Timestamp of transform")),
            ("parent_frame_id", string("Name of the parent frame")),
            ("child_frame_id", string("Name of the child frame")),
            ("translation", vector3("Translation component of the transform")),
            ("rotation", quaternion("Rotation component of the transform")),
        ],
    )
}

/// `foxglove.FrameTransforms`, as the schema record's text: what Foxglove's 3D panel builds
/// its frame tree from.
pub fn frame_transforms() -> &'static str {
    static TEXT: OnceLock<String> = OnceLock::new();
    TEXT.get_or_init(|| {
        schema_text(message(
            "foxglove.FrameTransforms",
            "An array of FrameTransform messages",
            vec![("transforms", list(frame_transform(), "Array of transforms"))],
        ))
    })
}

fn force(description: &str) -> Value {
    json!({
        "type": "object",
        "description": description,
        "properties": { "x": number("x (base frame)"), "y": number("y (base frame)"), "z": number("z (base frame)") },
        "required": ["x", "y", "z"]
    })
}

/// `tacdex.NetForce`: plain numbers, so that Foxglove's Plot panel draws them.
pub fn net_force() -> &'static str {
    static TEXT: OnceLock<String> = OnceLock::new();
    TEXT.get_or_init(|| {
        json!({
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": "tacdex.NetForce",
            "description": "Net force of the whole hand and of each sensor, in the hand's base frame, from the latest block of every sensor",
            "type": "object",
            "properties": {
                "timestamp": time("= log_time"),
                "frame_id": { "type": "string", "description": "the hand's base link" },
                "units": { "type": "string", "enum": ["N", "raw/divisor"], "description": "N where the hand description gives newtons_per_count, else raw counts / force_divisor" },
                "net": force("sum of the sensors' forces"),
                "net_norm": number("length of net"),
                "sensors": list(json!({
                    "type": "object",
                    "properties": {
                        "name": { "type": "string" },
                        "force": force("the sensor's net force"),
                        "normal": number("sum of the sensor's taxel normal forces (raw z), sensor frame")
                    },
                    "required": ["name", "force", "normal"]
                }), "one per sensor of the hand, in description order")
            },
            "required": ["timestamp", "frame_id", "units", "net", "net_norm", "sensors"]
        })
        .to_string()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What Foxglove's JSON Schema parser requires of every object in the tree.
    fn assert_foxglove_parsable(schema: &Value, path: &str) {
        assert_eq!(schema["type"], "object", "{path}: objects need \"type\": \"object\"");
        let props = schema["properties"].as_object().unwrap_or_else(|| panic!("{path}: no properties"));
        for (name, field) in props {
            let here = format!("{path}.{name}");
            if field.get("oneOf").is_some() {
                assert!(field["oneOf"].as_array().unwrap().iter().all(|a| a["const"].is_number()), "{here}");
                continue;
            }
            match field["type"].as_str() {
                Some("object") => assert_foxglove_parsable(field, &here),
                Some("array") => match field["items"]["type"].as_str() {
                    Some("object") => assert_foxglove_parsable(&field["items"], &here),
                    Some("string" | "number" | "integer" | "boolean") => {}
                    other => panic!("{here}: array items of type {other:?}"),
                },
                Some("string" | "number" | "integer" | "boolean") => {}
                other => panic!("{here}: type {other:?}"),
            }
        }
    }

    /// Every field of every object is required: all of them are always written.
    fn assert_all_required(schema: &Value, path: &str) {
        if let Some(props) = schema["properties"].as_object() {
            let mut required: Vec<&str> = schema["required"].as_array().into_iter().flatten().filter_map(Value::as_str).collect();
            required.sort_unstable();
            let fields: Vec<&str> = props.keys().map(String::as_str).collect();
            assert_eq!(required, fields, "{path}: required is not every field");
            for (name, field) in props {
                assert_all_required(field, &format!("{path}.{name}"));
            }
        }
        if schema["type"] == "array" {
            assert_all_required(&schema["items"], &format!("{path}[]"));
        }
    }

    #[test]
    fn schemas_are_what_foxglove_parses() {
        for text in [scene_update(), frame_transforms(), net_force()] {
            let v: Value = serde_json::from_str(text).unwrap();
            assert_foxglove_parsable(&v, v["title"].as_str().unwrap());
        }
        for text in [scene_update(), frame_transforms()] {
            let v: Value = serde_json::from_str(text).unwrap();
            assert_all_required(&v, v["title"].as_str().unwrap());
        }
        let v: Value = serde_json::from_str(scene_update()).unwrap();
        assert_eq!(v["title"], "foxglove.SceneUpdate");
        let entity = &v["properties"]["entities"]["items"];
        // every primitive list of Foxglove's SceneEntity, each with its item type
        for (list, title) in [
            ("arrows", "ArrowPrimitive"),
            ("cubes", "CubePrimitive"),
            ("spheres", "SpherePrimitive"),
            ("cylinders", "CylinderPrimitive"),
            ("lines", "LinePrimitive"),
            ("triangles", "TriangleListPrimitive"),
            ("texts", "TextPrimitive"),
            ("models", "ModelPrimitive"),
        ] {
            assert_eq!(entity["properties"][list]["items"]["title"], format!("foxglove.{title}"), "{list}");
            assert!(entity["required"].as_array().unwrap().contains(&json!(list)), "{list} not required");
        }
        let sphere = &entity["properties"]["spheres"]["items"];
        assert_eq!(sphere["required"], json!(["pose", "size", "color"]));
        let v: Value = serde_json::from_str(frame_transforms()).unwrap();
        assert_eq!(v["title"], "foxglove.FrameTransforms");
        let t = &v["properties"]["transforms"]["items"];
        assert_eq!(t["title"], "foxglove.FrameTransform");
        assert_eq!(t["properties"]["rotation"]["title"], "foxglove.Quaternion");
        assert_eq!(t["properties"]["translation"]["title"], "foxglove.Vector3");
    }
}
