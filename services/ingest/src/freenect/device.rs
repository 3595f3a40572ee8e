//! The libfreenect [`Backend`]: one context and one device, opened, pumped and closed on the
//! capture thread.

use super::capture::{Backend, Opened, Pump};
use super::sys;
use super::{
    DepthTable, FRAME_H, FRAME_W, NOMINAL_REFERENCE_DISTANCE_MM, NOMINAL_REFERENCE_PIXEL_SIZE_MM,
    zero_plane_intrinsics,
};
use std::ffi::{CStr, c_char, c_int, c_void};
use std::ptr;

/// Where the depth callback leaves a frame for [`Device::pump`]. Boxed, so libfreenect's
/// user pointer to it stays valid while the device is open.
struct Slot {
    frame: Option<Pump>,
}

pub(crate) struct Device {
    index: u32,
    ctx: *mut sys::freenect_context,
    dev: *mut sys::freenect_device,
    slot: Box<Slot>,
    player: bool,
}

impl Device {
    pub(crate) fn new(index: u32) -> Device {
        Device {
            index,
            ctx: ptr::null_mut(),
            dev: ptr::null_mut(),
            slot: Box::new(Slot { frame: None }),
            player: sys::registration_fns().is_none(),
        }
    }

    fn open_inner(&mut self) -> Result<Opened, String> {
        // SAFETY (this block and the calls below): the pointers passed are ours (out
        // parameters on the stack, the context and device libfreenect returned, the boxed
        // slot); each call follows libfreenect.h's contract, from this thread only.
        unsafe {
            let mut ctx = ptr::null_mut();
            let rc = sys::freenect_init(&mut ctx, ptr::null_mut());
            if rc < 0 || ctx.is_null() {
                return Err(format!(
                    "libfreenect could not start (freenect_init returned {rc}; can libusb reach the USB bus?)"
                ));
            }
            self.ctx = ctx;
            sys::freenect_set_log_callback(ctx, Some(log_cb));
            sys::freenect_set_log_level(ctx, sys::FREENECT_LOG_WARNING);
            // The camera alone: the motor and the microphones stay free for other programs.
            sys::freenect_select_subdevices(ctx, sys::FREENECT_DEVICE_CAMERA);
            let n = sys::freenect_num_devices(ctx);
            if n <= 0 {
                return Err(format!(
                    "no Kinect found (libfreenect sees {} devices): is it plugged in and powered \
                     (its own 12 V supply), and may this user open it (the udev rule in \
                     deploy/udev/, then replug)?",
                    n.max(0)
                ));
            }
            if self.index as c_int >= n {
                return Err(format!(
                    "no Kinect #{} (libfreenect sees {n}, numbered from 0)",
                    self.index
                ));
            }
            let mut dev = ptr::null_mut();
            let rc = sys::freenect_open_device(ctx, &mut dev, self.index as c_int);
            if rc < 0 || dev.is_null() {
                return Err(format!(
                    "cannot open Kinect #{} (freenect_open_device returned {rc}): in use by \
                     another program, or no permission for its USB device (the udev rule in \
                     deploy/udev/, then replug)",
                    self.index
                ));
            }
            self.dev = dev;
            let (table, intrinsics, origin) = match sys::registration_fns() {
                Some((copy, destroy)) => {
                    let mut reg = copy(dev);
                    let table = if reg.raw_to_mm_shift.is_null() {
                        None
                    } else {
                        let t = std::slice::from_raw_parts(
                            reg.raw_to_mm_shift,
                            sys::DEPTH_RAW_NO_VALUE as usize + 1,
                        );
                        Some(DepthTable::from_libfreenect(t))
                    };
                    let zp = reg.zero_plane_info;
                    destroy(&mut reg);
                    let (d, p) = (zp.reference_distance as f64, zp.reference_pixel_size as f64);
                    let usable = d.is_finite() && p.is_finite() && d > 0.0 && p > 0.0;
                    match table {
                        Some(t) if usable => (
                            t,
                            zero_plane_intrinsics(d, p),
                            format!("zero plane {d} mm / {p} mm"),
                        ),
                        _ => (
                            DepthTable::nominal(),
                            nominal_intrinsics(),
                            "the device gave no usable zero plane".to_string(),
                        ),
                    }
                }
                None => (
                    DepthTable::nominal(),
                    nominal_intrinsics(),
                    "no registration data in this libfreenect".to_string(),
                ),
            };
            let mode = sys::freenect_find_depth_mode(
                sys::FREENECT_RESOLUTION_MEDIUM,
                sys::FREENECT_DEPTH_11BIT,
            );
            if mode.is_valid == 0
                || mode.width as usize != FRAME_W
                || mode.height as usize != FRAME_H
                || mode.bytes as usize != FRAME_W * FRAME_H * 2
            {
                return Err(format!(
                    "libfreenect offers no 640x480 11-bit depth mode ({mode:?})"
                ));
            }
            let rc = sys::freenect_set_depth_mode(dev, mode);
            if rc < 0 {
                return Err(format!("freenect_set_depth_mode returned {rc}"));
            }
            self.slot.frame = None;
            sys::freenect_set_user(dev, (&mut *self.slot as *mut Slot).cast::<c_void>());
            sys::freenect_set_depth_callback(dev, Some(depth_cb));
            let rc = sys::freenect_start_depth(dev);
            if rc < 0 {
                return Err(format!("freenect_start_depth returned {rc}"));
            }
            Ok(Opened {
                description: format!(
                    "Kinect #{} {}: 640x480 11-bit depth at {} Hz, millimetres from {} ({origin}), \
                     fx {:.1} fy {:.1} cx {:.1} cy {:.1}",
                    self.index,
                    if self.player {
                        "(fakenect player)"
                    } else {
                        "open"
                    },
                    mode.framerate,
                    table.origin,
                    intrinsics.fx,
                    intrinsics.fy,
                    intrinsics.cx,
                    intrinsics.cy
                ),
                table,
                intrinsics,
                player: self.player,
            })
        }
    }
}

fn nominal_intrinsics() -> depthflow_contract::Intrinsics {
    zero_plane_intrinsics(
        NOMINAL_REFERENCE_DISTANCE_MM,
        NOMINAL_REFERENCE_PIXEL_SIZE_MM,
    )
}

impl Backend for Device {
    fn open(&mut self) -> Result<Opened, String> {
        let r = self.open_inner();
        if r.is_err() {
            self.close();
        }
        r
    }

    fn pump(&mut self) -> Pump {
        if self.ctx.is_null() {
            return Pump::Lost("not open".into());
        }
        let mut tv = libc::timeval {
            tv_sec: 0,
            tv_usec: 100_000,
        };
        // SAFETY: the context is open; the depth callback writes only into the boxed slot.
        let rc = unsafe { sys::freenect_process_events_timeout(self.ctx, &mut tv) };
        if let Some(f) = self.slot.frame.take() {
            return f;
        }
        if rc < 0 {
            if self.player {
                // fakenect returns -1 after the last line of its INDEX.txt
                return Pump::End;
            }
            return Pump::Lost(format!(
                "libfreenect's event loop returned {rc} (unplugged, or the USB link failed)"
            ));
        }
        Pump::Idle
    }

    fn close(&mut self) {
        // SAFETY: each pointer is the one libfreenect returned, closed once, then cleared.
        unsafe {
            if !self.dev.is_null() {
                sys::freenect_stop_depth(self.dev);
                sys::freenect_set_depth_callback(self.dev, None);
                sys::freenect_close_device(self.dev);
                self.dev = ptr::null_mut();
            }
            if !self.ctx.is_null() {
                sys::freenect_shutdown(self.ctx);
                self.ctx = ptr::null_mut();
            }
        }
        self.slot.frame = None;
    }
}

impl Drop for Device {
    fn drop(&mut self) {
        self.close();
    }
}

/// libfreenect's depth callback: copies the frame into the slot (it is only valid during the
/// call). Never unwinds: nothing here can panic but an allocation failure, which aborts.
unsafe extern "C" fn depth_cb(dev: *mut sys::freenect_device, depth: *mut c_void, timestamp: u32) {
    let wall_ns = depthflow_runtime::wall_ns();
    let mono_ns = depthflow_runtime::mono_ns();
    // SAFETY: the user pointer is the boxed slot set before the stream started; `depth` holds
    // the mode's 640 x 480 x 2 bytes (checked at open; under the player, the dump was checked
    // for exactly that many). fakenect's pixels follow a text header, so they may be
    // unaligned: they are read as bytes.
    unsafe {
        let slot = sys::freenect_get_user(dev).cast::<Slot>();
        if slot.is_null() || depth.is_null() {
            return;
        }
        let bytes = std::slice::from_raw_parts(depth.cast::<u8>(), FRAME_W * FRAME_H * 2);
        let raw = bytes
            .chunks_exact(2)
            .map(|b| u16::from_ne_bytes([b[0], b[1]]))
            .collect();
        (*slot).frame = Some(Pump::Frame {
            raw,
            stamp: timestamp,
            wall_ns,
            mono_ns,
        });
    }
}

/// libfreenect's log lines, into ours.
unsafe extern "C" fn log_cb(_ctx: *mut sys::freenect_context, level: c_int, msg: *const c_char) {
    if msg.is_null() {
        return;
    }
    // SAFETY: libfreenect passes a NUL-terminated message.
    let text = unsafe { CStr::from_ptr(msg) }.to_string_lossy();
    let text = text.trim_end();
    if level <= sys::FREENECT_LOG_WARNING {
        tracing::warn!("libfreenect: {text}");
    } else if level <= sys::FREENECT_LOG_INFO {
        tracing::info!("libfreenect: {text}");
    } else {
        tracing::debug!("libfreenect: {text}");
    }
}
