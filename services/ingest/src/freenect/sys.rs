//! Hand-written bindings to the few functions of libfreenect's C API (`libfreenect.h`,
//! `libfreenect_registration.h`, 0.5) that the Kinect source uses. Layouts were checked
//! against Debian's libfreenect-dev 0.5.3 with `sizeof`/`offsetof` (asserted below).
//!
//! The registration functions are looked up at run time (`dlsym`), not linked: `fakenect`'s
//! stand-in library has none of them, and a binary linked with `-z now` (Rust's default)
//! would not even start under it. Their absence is how the source tells the player from a
//! device (see `super::Backend`).

#![allow(non_camel_case_types)]

use std::ffi::{c_char, c_int, c_void};

/// `freenect_context` (opaque).
#[repr(C)]
pub struct freenect_context {
    _private: [u8; 0],
}

/// `freenect_device` (opaque).
#[repr(C)]
pub struct freenect_device {
    _private: [u8; 0],
}

pub const FREENECT_DEVICE_CAMERA: c_int = 0x02;
pub const FREENECT_RESOLUTION_MEDIUM: c_int = 1;
pub const FREENECT_DEPTH_11BIT: c_int = 0;
pub const FREENECT_LOG_WARNING: c_int = 2;
pub const FREENECT_LOG_INFO: c_int = 4;
/// `FREENECT_DEPTH_RAW_NO_VALUE`: the disparity of "no reading".
pub const DEPTH_RAW_NO_VALUE: u16 = 2047;

/// `freenect_frame_mode`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct freenect_frame_mode {
    pub reserved: u32,
    pub resolution: c_int,
    /// The union of video and depth format (both 32-bit enums).
    pub format: i32,
    pub bytes: i32,
    pub width: i16,
    pub height: i16,
    pub data_bits_per_pixel: i8,
    pub padding_bits_per_pixel: i8,
    pub framerate: i8,
    pub is_valid: i8,
}

/// `freenect_reg_info`: 29 `int32_t` registration parameters (only carried through here).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct freenect_reg_info {
    pub values: [i32; 29],
}

/// `freenect_reg_pad_info`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct freenect_reg_pad_info {
    pub start_lines: u16,
    pub end_lines: u16,
    pub cropping_lines: u16,
}

/// `freenect_zero_plane_info`: the IR camera's geometry, read from the device at open.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct freenect_zero_plane_info {
    /// IR camera to IR emitter, cm.
    pub dcmos_emitter_dist: f32,
    /// IR camera to RGB camera, cm.
    pub dcmos_rcmos_dist: f32,
    /// The IR camera's focal length, mm.
    pub reference_distance: f32,
    /// One pixel on the zero plane (at SXGA, 1280 wide), mm.
    pub reference_pixel_size: f32,
}

/// `freenect_registration`, as `freenect_copy_registration` returns it (tables malloc'd by
/// libfreenect; `freenect_destroy_registration` frees them).
#[repr(C)]
#[derive(Debug)]
pub struct freenect_registration {
    pub reg_info: freenect_reg_info,
    pub reg_pad_info: freenect_reg_pad_info,
    pub zero_plane_info: freenect_zero_plane_info,
    pub const_shift: f64,
    /// 2048 entries: disparity to millimetres (`FREENECT_DEPTH_MM` is this lookup).
    pub raw_to_mm_shift: *mut u16,
    pub depth_to_rgb_shift: *mut i32,
    pub registration_table: *mut [i32; 2],
}

const _: () = {
    assert!(std::mem::size_of::<freenect_frame_mode>() == 24);
    assert!(std::mem::size_of::<freenect_registration>() == 176);
    assert!(std::mem::offset_of!(freenect_registration, reg_pad_info) == 116);
    assert!(std::mem::offset_of!(freenect_registration, zero_plane_info) == 124);
    assert!(std::mem::offset_of!(freenect_registration, const_shift) == 144);
    assert!(std::mem::offset_of!(freenect_registration, raw_to_mm_shift) == 152);
};

pub type freenect_depth_cb =
    unsafe extern "C" fn(dev: *mut freenect_device, depth: *mut c_void, timestamp: u32);
pub type freenect_log_cb =
    unsafe extern "C" fn(ctx: *mut freenect_context, level: c_int, msg: *const c_char);

#[link(name = "freenect")]
unsafe extern "C" {
    pub fn freenect_init(ctx: *mut *mut freenect_context, usb_ctx: *mut c_void) -> c_int;
    pub fn freenect_shutdown(ctx: *mut freenect_context) -> c_int;
    pub fn freenect_set_log_level(ctx: *mut freenect_context, level: c_int);
    pub fn freenect_set_log_callback(ctx: *mut freenect_context, cb: Option<freenect_log_cb>);
    pub fn freenect_process_events_timeout(
        ctx: *mut freenect_context,
        timeout: *mut libc::timeval,
    ) -> c_int;
    pub fn freenect_num_devices(ctx: *mut freenect_context) -> c_int;
    pub fn freenect_select_subdevices(ctx: *mut freenect_context, subdevs: c_int);
    pub fn freenect_open_device(
        ctx: *mut freenect_context,
        dev: *mut *mut freenect_device,
        index: c_int,
    ) -> c_int;
    pub fn freenect_close_device(dev: *mut freenect_device) -> c_int;
    pub fn freenect_set_user(dev: *mut freenect_device, user: *mut c_void);
    pub fn freenect_get_user(dev: *mut freenect_device) -> *mut c_void;
    pub fn freenect_set_depth_callback(dev: *mut freenect_device, cb: Option<freenect_depth_cb>);
    pub fn freenect_find_depth_mode(res: c_int, fmt: c_int) -> freenect_frame_mode;
    pub fn freenect_set_depth_mode(dev: *mut freenect_device, mode: freenect_frame_mode) -> c_int;
    pub fn freenect_start_depth(dev: *mut freenect_device) -> c_int;
    pub fn freenect_stop_depth(dev: *mut freenect_device) -> c_int;
}

pub type CopyRegistrationFn = unsafe extern "C" fn(*mut freenect_device) -> freenect_registration;
pub type DestroyRegistrationFn = unsafe extern "C" fn(*mut freenect_registration) -> c_int;

/// `freenect_copy_registration` and `freenect_destroy_registration` of the loaded
/// libfreenect, if it has them (a real one does, `fakenect`'s does not).
pub fn registration_fns() -> Option<(CopyRegistrationFn, DestroyRegistrationFn)> {
    // SAFETY: dlsym with RTLD_DEFAULT searches the libraries already loaded; the names are
    // NUL-terminated literals. A non-null result is the function of that name, whose C
    // signature is the one declared in libfreenect_registration.h and mirrored by the types.
    unsafe {
        let copy = libc::dlsym(libc::RTLD_DEFAULT, c"freenect_copy_registration".as_ptr());
        let destroy = libc::dlsym(
            libc::RTLD_DEFAULT,
            c"freenect_destroy_registration".as_ptr(),
        );
        if copy.is_null() || destroy.is_null() {
            return None;
        }
        Some((
            std::mem::transmute::<*mut c_void, CopyRegistrationFn>(copy),
            std::mem::transmute::<*mut c_void, DestroyRegistrationFn>(destroy),
        ))
    }
}
