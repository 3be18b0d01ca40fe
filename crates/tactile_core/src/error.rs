//! Typed errors. Every variant names the element at fault so that a message read from
//! Python says what to fix.
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum TactileError {
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },

    #[error("malformed URDF: {0}")]
    UrdfParse(String),

    #[error("URDF joint '{joint}' has type '{kind}', which is not supported (use revolute, continuous, prismatic or fixed)")]
    UnsupportedJointType { joint: String, kind: String },

    #[error("URDF joint '{joint}' names {role} link '{link}', which is not defined")]
    UnknownLink { joint: String, role: &'static str, link: String },

    #[error("URDF link '{link}' is defined twice")]
    DuplicateLink { link: String },

    #[error("URDF link '{link}' is the child of two joints ('{first}' and '{second}'): the kinematic graph must be a tree")]
    TwoParents { link: String, first: String, second: String },

    #[error("URDF kinematic graph has a cycle through link '{link}'")]
    Cycle { link: String },

    #[error("URDF has {count} root links ({roots}): a robot must form one tree")]
    MultipleRoots { count: usize, roots: String },

    #[error("URDF has no links")]
    Empty,

    #[error("non-finite number in {element}: {field} = {value}")]
    NonFinite { element: String, field: &'static str, value: String },

    #[error("URDF joint '{joint}' has a zero-length axis")]
    ZeroAxis { joint: String },

    #[error("joint '{joint}' mimics '{leader}', which is not a movable joint of this URDF")]
    BadMimic { joint: String, leader: String },

    #[error("unknown link '{name}' (known links: {known})")]
    UnknownLinkName { name: String, known: String },

    #[error("unknown joint '{name}' in {context} (actuated joints: {known})")]
    UnknownJointName { name: String, context: String, known: String },

    #[error("hand description {path}: {message}")]
    Description { path: String, message: String },

    #[error("{what}: expected {expected}, got {got}")]
    Shape { what: String, expected: String, got: String },

    #[error("{what} contains a non-finite value (NaN or inf) at index {index}")]
    NonFiniteInput { what: String, index: usize },

    #[error("{0}")]
    InvalidArgument(String),

    #[error("{what}: needs {} of memory, {}; process fewer at a time (e.g. in chunks) or write into preallocated arrays", fmt_bytes(*.bytes), fmt_available(*.available))]
    OutOfMemory { what: String, bytes: Option<u64>, available: Option<u64> },
}

fn fmt_bytes(b: Option<u64>) -> String {
    match b {
        Some(b) => format!("{b} bytes ({:.1} GiB)", b as f64 / (1u64 << 30) as f64),
        None => "more bytes than a 64-bit size can count".into(),
    }
}

fn fmt_available(a: Option<u64>) -> String {
    match a {
        Some(a) => {
            let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
            // what `alloc::ensure` compares with: the available memory less its margin
            format!("and {:.1} GiB may be taken ({:.1} GiB available, less a margin)", gib(crate::alloc::usable_bytes(a)), gib(a))
        }
        None => "which cannot be allocated".into(),
    }
}

pub type Result<T> = std::result::Result<T, TactileError>;
