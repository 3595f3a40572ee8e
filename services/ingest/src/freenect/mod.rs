//! `freenect:INDEX[?fx=&fy=&cx=&cy=]`: a Kinect v1 (the paper's sensor) through libfreenect,
//! live, 640 x 480 at 30 Hz. Needs the cargo feature `freenect` (and Debian's
//! `libfreenect-dev`); without it the spec is a clear error. Tested through libfreenect's own
//! player, `fakenect DUMP_DIR program args`, which replays a recorder dump through the same
//! API ([`dump`] writes such dumps).
//!
//! # Depth
//!
//! The device streams 11-bit disparities (`FREENECT_DEPTH_11BIT`); each becomes millimetres
//! through a 2048-entry table:
//!
//! - with a device, libfreenect's own table (`raw_to_mm_shift` of
//!   `freenect_copy_registration`), computed from the zero-plane parameters and the constant
//!   shift the library reads from that device: the values of `FREENECT_DEPTH_MM`, in the depth
//!   camera's own frame (not registered to the colour camera, which this pipeline does not
//!   use, so no pixel is moved or lost by the reprojection). One deviation: libfreenect clamps
//!   depths beyond 10 m to 10,000 mm; here they are 0 (no reading), since a clamped reading
//!   would be a wall at 10 m.
//! - without registration data (`fakenect`'s library has none), the standard inverse-linear
//!   disparity model `z = 1 / (a d + b)` with the coefficients NYU Depth v2 calibrated for its
//!   Kinect, `m = 351.3 / (1092.5 - d)`: the `nyu-raw:` source's conversion, so a raw NYU
//!   frame replayed through the player gives the depth `nyu-raw:` reads from the file.
//!
//! 2047 (and anything above it) is no reading (0).
//!
//! # Intrinsics
//!
//! From the zero plane, as libfreenect's `freenect_camera_to_world` uses it:
//! `fx = fy = reference_distance / (2 reference_pixel_size)` (the pixel size is given at
//! 1280 x 1024; VGA is that cropped to 1280 x 960 and halved), `cx = 320`, `cy = 240`. With a
//! device the values are its own; without, every Kinect's nominal 120 mm and 0.1042 mm
//! (fx = 575.8). `?fx=&fy=&cx=&cy=` override them (say, from a checkerboard calibration).
//!
//! # Time
//!
//! The header's `device_stamp` is the Kinect's own 60 MHz clock at the frame
//! ([`depthflow_contract::FLAG_DEVICE_STAMP`]); `capture_wall_ns` and the monotonic capture
//! time are the host's when libfreenect delivered it, so the end-to-end latency starts there,
//! not when ingest asked for the next frame. `timestamp_ns` (for `--realtime`) is the device
//! clock unwrapped, in ns.
//!
//! # A device that goes away
//!
//! A capture thread runs libfreenect's event loop. When the device stops answering (an error
//! from the event loop, or no frame for 3 s), it closes it and opens it again, after 250 ms,
//! then twice as long each time up to 5 s, for as long as it takes; the stream goes on when
//! the Kinect is back (a `warn` when it goes, one every minute while it is away, an `info`
//! when it is back). The player instead ends the stream at the end of its dump. No device
//! at start is an error naming the likely causes (unplugged, no USB permission: see the
//! udev rule in `deploy/udev/`).
//!
//! # Frames the graph cannot take
//!
//! A device does not wait: when ingest has not taken the last two frames, the oldest is
//! dropped (counted, `warn` once a minute), so a slow graph sees the newest frames rather
//! than a growing delay. The player waits for the graph instead (a file loses nothing).

pub mod dump;

#[cfg(any(feature = "freenect", test))]
mod capture;
#[cfg(feature = "freenect")]
mod device;
#[cfg(feature = "freenect")]
mod sys;

use crate::util::{check_options, parse_option, spec_err};
use crate::{Source, SourceError, SourceOptions, SourceSpec};
use depthflow_contract::Intrinsics;

/// A Kinect v1 depth frame.
pub const FRAME_W: usize = 640;
pub const FRAME_H: usize = 480;
/// The disparity of "no reading" (`FREENECT_DEPTH_RAW_NO_VALUE`).
pub const RAW_NO_VALUE: u16 = 2047;
/// libfreenect clamps its millimetres here (`FREENECT_DEPTH_MM_MAX_VALUE`).
pub const MM_MAX_VALUE: u16 = 10_000;
/// The Kinect's clock.
pub const TICKS_PER_SECOND: u64 = 60_000_000;
/// Every Kinect v1's zero plane, nominally: the IR camera's focal length and the size of one
/// pixel on the zero plane (at 1280 x 1024), mm.
pub const NOMINAL_REFERENCE_DISTANCE_MM: f64 = 120.0;
pub const NOMINAL_REFERENCE_PIXEL_SIZE_MM: f64 = 0.1042;

/// The depth camera's intrinsics at 640 x 480 from its zero plane (see the module doc).
pub fn zero_plane_intrinsics(
    reference_distance_mm: f64,
    reference_pixel_size_mm: f64,
) -> Intrinsics {
    let f = reference_distance_mm / (2.0 * reference_pixel_size_mm);
    Intrinsics {
        fx: f,
        fy: f,
        cx: FRAME_W as f64 / 2.0,
        cy: FRAME_H as f64 / 2.0,
    }
}

/// Disparity (0..2047) to millimetres.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthTable {
    mm: Vec<u16>,
    /// Where the table came from, for the logs.
    pub origin: &'static str,
}

impl DepthTable {
    /// The standard disparity model with NYU's coefficients (no registration data).
    pub fn nominal() -> DepthTable {
        DepthTable {
            mm: (0..RAW_NO_VALUE + 1)
                .map(crate::nyu::disparity_to_mm)
                .collect(),
            origin: "standard disparity model, NYU's coefficients (no registration data)",
        }
    }

    /// libfreenect's `raw_to_mm_shift` of a device (2048 entries). Depths libfreenect would
    /// clamp to 10 m are no reading here.
    pub fn from_libfreenect(raw_to_mm: &[u16]) -> DepthTable {
        let mm = (0..=RAW_NO_VALUE as usize)
            .map(|d| match raw_to_mm.get(d) {
                Some(&v) if d < RAW_NO_VALUE as usize && v < MM_MAX_VALUE => v,
                _ => 0,
            })
            .collect();
        DepthTable {
            mm,
            origin: "the device's registration data (libfreenect's FREENECT_DEPTH_MM table)",
        }
    }

    /// One disparity to millimetres (0 = no reading).
    pub fn mm(&self, raw: u16) -> u16 {
        self.mm.get(raw as usize).copied().unwrap_or(0)
    }

    /// A frame of disparities to millimetres.
    pub fn convert(&self, raw: &[u16]) -> Vec<u16> {
        raw.iter().map(|&d| self.mm(d)).collect()
    }
}

pub fn open(spec: &SourceSpec, _opts: &SourceOptions) -> Result<Box<dyn Source>, SourceError> {
    check_options(spec, &["fx", "fy", "cx", "cy"])?;
    let index: u32 = spec.path.parse().ok().filter(|&i| i < 64).ok_or_else(|| {
        spec_err(
            spec,
            "expected freenect:INDEX, a device number (0 = the first Kinect)",
        )
    })?;
    let overrides = Overrides::parse(spec)?;
    start_device(spec, index, overrides)
}

#[cfg(not(feature = "freenect"))]
fn start_device(
    spec: &SourceSpec,
    _index: u32,
    _overrides: Overrides,
) -> Result<Box<dyn Source>, SourceError> {
    Err(spec_err(
        spec,
        "this build has no Kinect support: build with `--features freenect` (needs Debian's \
         libfreenect-dev; deploy/install-deps.sh installs it)",
    ))
}

#[cfg(feature = "freenect")]
fn start_device(
    spec: &SourceSpec,
    index: u32,
    overrides: Overrides,
) -> Result<Box<dyn Source>, SourceError> {
    // Under the player, a broken dump would end the process (exit(1)) or be read past its end
    // by libfreenect's stand-in; check it while an error can still say why.
    if let Some(dir) = std::env::var_os("FAKENECT_PATH")
        && sys::registration_fns().is_none()
    {
        let dir = std::path::PathBuf::from(dir);
        let n = dump::check(&dir).map_err(|e| spec_err(spec, e.to_string()))?;
        tracing::info!(
            "freenect:{index}: fakenect dump {} with {n} depth frames",
            dir.display()
        );
    }
    let source = capture::FreenectSource::start(
        move || device::Device::new(index),
        index,
        overrides,
        capture::Policy::default(),
    )
    .map_err(|reason| SourceError::Other(format!("freenect:{index}: {reason}")))?;
    Ok(Box::new(source))
}

/// `?fx=&fy=&cx=&cy=`: each replaces the device's value.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Overrides {
    fx: Option<f64>,
    fy: Option<f64>,
    cx: Option<f64>,
    cy: Option<f64>,
}

impl Overrides {
    fn parse(spec: &SourceSpec) -> Result<Overrides, SourceError> {
        let o = Overrides {
            fx: parse_option(spec, "fx")?,
            fy: parse_option(spec, "fy")?,
            cx: parse_option(spec, "cx")?,
            cy: parse_option(spec, "cy")?,
        };
        for (k, v) in [("fx", o.fx), ("fy", o.fy)] {
            if v.is_some_and(|v| !(v.is_finite() && v > 0.0)) {
                return Err(spec_err(spec, format!("{k} must be a positive number")));
            }
        }
        for (k, v) in [("cx", o.cx), ("cy", o.cy)] {
            if v.is_some_and(|v| !v.is_finite()) {
                return Err(spec_err(spec, format!("{k} must be a number")));
            }
        }
        Ok(o)
    }
}
