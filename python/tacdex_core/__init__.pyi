# Type stub of the compiled extension (crates/tacdex_py), which `tacdex_core` re-exports
# whole. Shapes are in the docstrings: N frames, J joints, T taxels, S sensors, L links.
# tests/test_stubs.py runs mypy's stubtest: every public name of the module, every method and
# attribute of its classes, is declared here with the parameters the extension accepts.
from collections.abc import Mapping, Sequence
from os import PathLike
from types import TracebackType
from typing import Any, Literal, final

import numpy as np
import numpy.typing as npt

__version__: str
__all__ = ["__version__", "Robot", "Hand", "FEATURE_KEYS", "_memory_queries", "_memory_figures", "Gen2Decoder", "Gen3Parser", "PortReader", "Recorder", "gen3_read_request", "log_main",
           "Gen2Block", "StampedBlock", "Gen2Stats", "Gen3Stats", "PortStats", "RecorderSummary", "HandWiring"]

FEATURE_KEYS: list[str]
"""Every key `Hand.featurize` can return, in the order it computes them."""

_Path = str | PathLike[str]
_F32 = npt.NDArray[np.float32]
_F64 = npt.NDArray[np.float64]
_I16 = npt.NDArray[np.int16]
_I64 = npt.NDArray[np.int64]

@final
class Robot:
    """A kinematic tree from a URDF (arms, legged robots, hands); meshes are never opened."""

    @staticmethod
    def from_urdf(path: _Path) -> Robot:
        """Load a URDF file (`package://` and missing meshes are fine)."""
    @staticmethod
    def from_urdf_string(text: str) -> Robot:
        """Parse URDF text."""
    @property
    def name(self) -> str: ...
    @property
    def root_link(self) -> str: ...
    @property
    def num_dof(self) -> int: ...
    @property
    def joint_names(self) -> list[str]:
        """Actuated joints in URDF order (mimic joints follow their leader and are not listed)."""
    @property
    def link_names(self) -> list[str]: ...
    @property
    def link_parents(self) -> list[str | None]:
        """The parent link of each link (`link_names` order), None for the root."""
    @property
    def link_visuals(self) -> list[dict[str, Any]]:
        """Every link's URDF `<visual>` elements: {link, shape ("box", "cylinder", "capsule",
        "sphere", "mesh"), size, origin (4, 4) float64 in the link frame, filename (meshes
        only)}. size: box [x, y, z]; cylinder and capsule [radius, length] along local z;
        sphere [radius]; mesh its scale. As the file gives them (not checked: no part of FK)."""
    @property
    def joint_limits(self) -> list[tuple[float, float]]:
        """(lower, upper) per actuated joint; continuous joints are unbounded."""
    def link_poses(self, q: npt.ArrayLike, base: str | None = None) -> _F64:
        """Poses of every link (`link_names` order) relative to `base` (default: the root):
        q (N, ndof) -> (N, L, 4, 4) float64, or (ndof,) -> (L, 4, 4)."""

@final
class Hand:
    """A sensorised hand: its URDF kinematics and the description of its tactile sensors."""

    @staticmethod
    def from_description(path: _Path, urdf: _Path | None = None) -> Hand:
        """Load a hand description (TOML); `urdf` replaces the URDF the description names."""
    @property
    def name(self) -> str: ...
    @property
    def base_link(self) -> str: ...
    @property
    def num_joints(self) -> int: ...
    @property
    def num_sensors(self) -> int: ...
    @property
    def num_taxels(self) -> int: ...
    @property
    def taxels_per_sensor(self) -> list[int]:
        """Taxel count of each sensor, in sensor order: the block sizes of the (T, 3) layout."""
    @property
    def description_path(self) -> str | None:
        """The description file this hand was loaded from."""
    @property
    def urdf_path(self) -> str | None:
        """The URDF file this hand was loaded from."""
    @property
    def robot(self) -> Robot:
        """The hand's kinematic tree (its URDF as loaded): link poses, parents, visuals. Its
        joint vector is in URDF order: map driver-order joints by `joint_names`."""
    @property
    def joint_names(self) -> list[str]:
        """URDF joint names in the driver's order: the columns of `joints`."""
    @property
    def joint_limits(self) -> list[tuple[float, float]]:
        """(lower, upper) of each joint, driver order."""
    @property
    def sensor_names(self) -> list[str]: ...
    @property
    def sensor_types(self) -> list[str]:
        """Sensor type name of each sensor."""
    @property
    def sensor_links(self) -> list[str]:
        """Link each sensor is mounted on."""
    @property
    def sensor_fingers(self) -> list[str | None]:
        """Finger each sensor belongs to (None where the description does not say)."""
    @property
    def sensor_parts(self) -> list[str | None]:
        """"tip" or "pulp" of each sensor (None where the description does not say)."""
    @property
    def force_axes(self) -> _F64:
        """Each sensor's force axes (S, 3, 3) float64: f_link = M f_sensor."""
    @property
    def wiring(self) -> HandWiring:
        """The driver's wiring from the `[driver]` table, as tacdex-log reads it."""
    def feature_layout(
        self, rotation: Literal["euler", "quat", "rot6d"] = "euler", pose: Literal["sensor", "taxel"] = "sensor"
    ) -> dict[str, dict[str, slice]]:
        """Where each quantity sits in the last axis of `canonical` and `raw9`: {"canonical":
        {"position", "rotation", "taxel", "force", "pose"}, "raw9": {"position", "rotation",
        "force", "pose"}} as slices; "pose" spans the pose-dependent columns."""
    @property
    def sensor_offsets(self) -> _F32:
        """Sensor origin offsets in their link frames, (S, 4, 4)."""
    @property
    def sensor_taxels(self) -> list[tuple[int, int]]:
        """(first taxel, taxel count) of each sensor in the (T, 3) force layout."""
    @property
    def taxel_offsets(self) -> _F32:
        """Taxel positions in their sensor frames (T, 3), metres."""
    @property
    def canonical_taxels(self) -> _F32:
        """Canonical taxel coordinates (T, 3): each sensor centred, diagonal 2."""
    @property
    def force_divisor(self) -> list[float]:
        """Force scale per sensor: features carry raw / divisor."""
    @property
    def newtons_per_count(self) -> list[float | None]:
        """Newtons per raw count of each sensor (None where the description does not say)."""
    @property
    def image_shape(self) -> tuple[int, int]:
        """(H, W) of `tactile_image`."""
    def featurize(
        self,
        joints: npt.ArrayLike,
        raw_force: npt.ArrayLike,
        *,
        rotation: Literal["euler", "quat", "rot6d"] = "euler",
        pose: Literal["sensor", "taxel"] = "sensor",
        base_rotation: npt.ArrayLike | None = None,
        keys: Sequence[str] | None = None,
        out: dict[str, _F32] | None = None,
    ) -> dict[str, _F32]:
        """Tactile features of a batch: joints (N, J) driver order, raw_force (N, T, 3) raw
        counts of any numeric dtype (one frame: (J,) and (T, 3)). float32 arrays:
        sensor_pose (N,S,4,4), taxel_xyz (N,T,3), canonical (N,T,12), raw9 (N,T,9),
        flat_force (N,3T), net_force (N,3), sensor_net_force (N,S,3), net_torque (N,3).
        `base_rotation` (N,3,3) expresses every output in a rotated base frame; `keys` limits
        what is computed; `out` holds preallocated C-contiguous float32 arrays to fill and
        return."""
    def tactile_image(self, raw_force: npt.ArrayLike) -> _F32:
        """Whole-hand tactile image (T-DEX): raw_force (N, T, 3) -> (N, 3, H, W) float32."""
    def edge_index(
        self,
        kind: Literal["four", "eight"] = "four",
        self_loops: bool = True,
        batch: int = 1,
        tip_pulp: bool = False,
        thumb_fingers: bool = False,
    ) -> _I64:
        """Taxel graph as a PyG edge_index (2, E * batch) int64, graph g's nodes offset by
        g * num_taxels."""

# The driver's results: frozen records with typed, read-only attributes (the blocks' counts
# are read-only arrays too) and a __repr__ that lists them.

@final
class HandWiring:
    """A hand description's `[driver]` table (`Hand.wiring`)."""

    @property
    def profile(self) -> Literal["gen2", "gen3"]: ...
    @property
    def baud(self) -> int: ...
    @property
    def ports(self) -> list[list[str]]:
        """GEN2: per port the sensor names of its [first pulp, first tip, second pulp, second tip]."""
    @property
    def gen3(self) -> list[tuple[int, int]]:
        """GEN3: (address, taxels) of each polled module, port i polling module i."""

@final
class Gen2Block:
    """A valid GEN2 block, as `Gen2Decoder` cut it from the stream."""

    @property
    def part(self) -> Literal["tip", "pulp"]: ...
    @property
    def group(self) -> int:
        """0: the port's first finger (0xEE), 1: its second (0xFF)."""
    @property
    def status(self) -> int: ...
    @property
    def counts(self) -> _I16:
        """Raw counts (15, 3) int16 in layout order (read-only)."""
    @property
    def trailer(self) -> bytes:
        """The block's last two bytes, undecoded."""

@final
class StampedBlock:
    """A block from `PortReader.read` with its port index, its sequence number on that port
    (from 0) and its stamps: `mono_ns` (CLOCK_MONOTONIC when the read that completed it
    returned) and `wall_ns` (ns since the Unix epoch). Constructible, for stand-ins."""

    def __new__(
        cls,
        part: Literal["tip", "pulp"],
        group: int,
        counts: npt.ArrayLike,
        mono_ns: int,
        wall_ns: int = 0,
        seq: int = 0,
        port: int = 0,
        status: int = 1,
        trailer: bytes = b"",
    ) -> StampedBlock: ...
    @property
    def port(self) -> int: ...
    @property
    def seq(self) -> int: ...
    @property
    def mono_ns(self) -> int: ...
    @property
    def wall_ns(self) -> int: ...
    @property
    def part(self) -> Literal["tip", "pulp"]: ...
    @property
    def group(self) -> int: ...
    @property
    def status(self) -> int: ...
    @property
    def counts(self) -> _I16:
        """Raw counts (taxels, 3) int16 (read-only)."""
    @property
    def trailer(self) -> bytes: ...

@final
class Gen2Stats:
    """A GEN2 decoder's counters, cumulative since it was made."""

    @property
    def bytes_in(self) -> int: ...
    @property
    def blocks_ok(self) -> int: ...
    @property
    def bytes_skipped(self) -> int:
        """Bytes that belonged to no block."""
    @property
    def resyncs(self) -> int:
        """Times the decoder lost sync and searched for a header."""
    @property
    def invalid_status(self) -> int:
        """Complete blocks whose status byte was not 0x01."""
    @property
    def bad_length(self) -> int:
        """Blocks cut short (a header inside them, or the stream ended)."""

@final
class Gen3Stats:
    """A GEN3 parser's counters, cumulative since it was made."""

    @property
    def bytes_in(self) -> int: ...
    @property
    def responses_ok(self) -> int: ...
    @property
    def bytes_skipped(self) -> int: ...
    @property
    def resyncs(self) -> int: ...
    @property
    def bad_checksum(self) -> int: ...
    @property
    def bad_length(self) -> int: ...

@final
class PortStats:
    """One port's counters, with its decoder's."""

    @property
    def path(self) -> str: ...
    @property
    def blocks(self) -> int: ...
    @property
    def bytes(self) -> int: ...
    @property
    def reconnects(self) -> int: ...
    @property
    def disconnects(self) -> int: ...
    @property
    def read_errors(self) -> int: ...
    @property
    def gen2(self) -> Gen2Stats: ...
    @property
    def gen3(self) -> Gen3Stats: ...
    @property
    def gen3_timeouts(self) -> int: ...

@final
class RecorderSummary:
    """What a closed `Recorder` wrote."""

    @property
    def files(self) -> list[str]:
        """The files written (more than one when split)."""
    @property
    def messages(self) -> int: ...
    @property
    def per_topic(self) -> dict[str, int]: ...
    @property
    def first_ns(self) -> int | None:
        """The first message's log time (ns since the Unix epoch); None when none was written."""
    @property
    def last_ns(self) -> int | None: ...
    @property
    def dropped(self) -> int:
        """Messages that could not be written (the cause is `error`)."""
    @property
    def error(self) -> str | None: ...

@final
class Gen2Decoder:
    """Incremental GEN2 stream decoder; `push` returns the valid blocks its bytes complete."""

    def __new__(cls) -> Gen2Decoder: ...
    def push(self, data: bytes | bytearray | memoryview) -> list[Gen2Block]: ...
    def flush(self) -> list[Gen2Block]:
        """The line is idle: decide a complete block held back for lookahead."""
    def reset(self) -> list[Gen2Block]:
        """End of stream: flush, then count an incomplete block as bad_length and drop it."""
    def pending(self) -> int:
        """Bytes held back (partial block or lookahead)."""
    def stats(self) -> Gen2Stats: ...

@final
class Gen3Parser:
    """GEN3 response parser for responses of `taxels` taxels."""

    def __new__(cls, taxels: int, trailing_lrc: bool = False) -> Gen3Parser: ...
    def push(self, data: bytes | bytearray | memoryview) -> list[_I16]:
        """The completed responses' counts, each int16 (taxels, 3)."""
    def stats(self) -> Gen3Stats: ...

@final
class PortReader:
    """Live blocks from one serial port, read by a background thread that keeps the port open
    and reconnects after a pulled cable."""

    def __new__(cls, path: _Path, profile: str = "gen2", baud: int | None = None, index: int = 0) -> PortReader: ...
    def read(self, timeout: float = 1.0) -> list[StampedBlock]:
        """Blocks that arrived within `timeout` seconds (maybe [])."""
    def events(self) -> list[tuple[str, str]]:
        """Port status changes so far: (kind, detail), kind in open/disconnect/reconnect."""
    def stats(self) -> PortStats: ...
    def close(self) -> None: ...
    def __enter__(self) -> PortReader: ...
    def __exit__(self, _a: type[BaseException] | None, _b: BaseException | None, _c: TracebackType | None) -> None: ...

@final
class Recorder:
    """MCAP recorder (docs/log_format.md): every write is copied and queued for a background
    thread, so the caller's control loop never blocks on I/O. Timestamps are ns since the
    Unix epoch (t_ns=None: now)."""

    def __new__(
        cls,
        path: _Path,
        sensor_names: Sequence[str] | None = None,
        metadata: Mapping[str, str] | None = None,
        chunk_ms: int = 500,
        split_bytes: int | None = None,
        split_seconds: float | None = None,
        sensor_taxels: Sequence[int] | None = None,
        foxglove_scene: Hand | None = None,
        scene_hz: float = 30.0,
        scene_full_scale: float | None = None,
    ) -> Recorder:
        """`sensor_taxels` (`Hand.taxels_per_sensor`): taxels of each of `sensor_names`
        (default 15 each, PaXini GEN2). `foxglove_scene`: also write the hand's taxels as a
        Foxglove 3D scene (/foxglove/taxels, at most `scene_hz` per second of log time) and
        its net force (/foxglove/net_force), from the tactile and /joint_states writes;
        `scene_full_scale`: normal force at the top of the colour map (docs/foxglove.md)."""
    @property
    def closed(self) -> bool: ...
    def write_tactile(self, sensor: str | None, counts: npt.ArrayLike, t_ns: int | None = None) -> None:
        """Raw counts of one sensor (its taxels, 3), or of the whole hand (sensor=None,
        (sum(sensor_taxels), 3), split in sensor_names order)."""
    def write_joints(
        self,
        names: Sequence[str],
        positions: Sequence[float],
        t_ns: int | None = None,
        velocity: Sequence[float] | None = None,
        effort: Sequence[float] | None = None,
        topic: str = "/joint_states",
    ) -> None: ...
    def write_action(self, values: Sequence[float], t_ns: int | None = None, names: Sequence[str] | None = None,
                     topic: str = "/action") -> None: ...
    def write_image(self, camera: str, image: bytes | npt.NDArray[np.uint8], t_ns: int | None = None) -> None:
        """Encoded JPEG/PNG bytes, or a uint8 (H, W, 3) RGB array (encoded as PNG on the
        writer thread); logged on /camera/<camera>."""
    def write_depth(self, camera: str, depth: npt.NDArray[np.floating[Any]] | npt.NDArray[np.uint16],
                    t_ns: int | None = None, scale_m: float = 0.001) -> None:
        """A depth image aligned to `camera`'s colour, on /depth/<camera>: a 16-bit grey PNG
        (encoded on the writer thread) of units of `scale_m` metres; float (H, W) metres
        (NaN, inf, 0 or less, or past 65535 units: 0, no reading) or uint16 (H, W) units."""
    def set_metadata(self, name: str, metadata: Mapping[str, str]) -> None: ...
    def flush(self) -> None:
        """Block until everything written so far is in a closed chunk on the OS."""
    def close(self) -> RecorderSummary:
        """Finish the file (summary, indexes)."""
    def __enter__(self) -> Recorder: ...
    def __exit__(self, _a: type[BaseException] | None, _b: BaseException | None, _c: TracebackType | None) -> None: ...

def _memory_queries() -> int:
    """How many times this process has read the kernel's memory figure (/proc/meminfo) for
    the MemoryError checks; only requests above 64 MiB read it. For tests."""

def _memory_figures() -> tuple[int, int] | None:
    """(available, usable) bytes: the memory the MemoryError checks see (MemAvailable +
    SwapFree, capped by the cgroup's room) and what one request may take of it (less a
    margin: an eighth, at least 512 MiB); None where the kernel does not say. For tests."""

def gen3_read_request(address: int, taxels: int) -> bytes:
    """GEN3 distributed-force read request (with LRC) for module `address`."""

def log_main(argv: Sequence[str]) -> int:
    """Run the `tacdex-log` CLI in this process (GIL released); returns its exit code."""
