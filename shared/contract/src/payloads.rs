use crate::{
    CLASS_NAME_LEN, ContractError, EdgeHeader, FrameHeader, MAX_FAMILIES, MAX_SEGMENTS,
    MAX_VECTOR_DIM, frame::expect_len, read_fixed_str, write_fixed_str,
};
use iceoryx2::prelude::*;

/// Kind of a segment in the segment table.
pub const SEGMENT_PLANE: u8 = 1;
pub const SEGMENT_OBJECT: u8 = 2;
/// A segment that is not an object the graph names: it rests on no support, lies outside
/// the working volume, or is too flat, too tall or too large for an object (the segment
/// stage's support test; [`SegmentRecord::reason`] says which). Labelled in the label image
/// like any segment, never described or classified.
pub const SEGMENT_STRUCTURE: u8 = 3;

/// Why a segment is [`SEGMENT_STRUCTURE`] ([`SegmentRecord::reason`]); 0 for the other kinds.
pub const REASON_NONE: u8 = 0;
/// No near-horizontal plane under it within the contact tolerance (a wall hanging, blinds,
/// what lies behind a window, the edge of the desk).
pub const REASON_NO_SUPPORT: u8 = 1;
/// Its footprint lies outside its supporting plane's extent (the plane's band continues
/// past the table).
pub const REASON_OFF_SURFACE: u8 = 2;
/// It rises less above its support than an object does (paper, a cable lying flat, a
/// piece of the table the plane's band missed).
pub const REASON_FLAT: u8 = 3;
/// It rises higher above its support than an object does, or is larger than one.
pub const REASON_TOO_LARGE: u8 = 4;
/// Nearer or farther from the camera than the working volume.
pub const REASON_OUT_OF_RANGE: u8 = 5;
/// It lies under another support surface (things under the table).
pub const REASON_UNDER_SURFACE: u8 = 6;
/// Highest reason code.
pub const REASON_MAX: u8 = 6;

/// Name of a structure reason (for logs, JSON and stats).
pub fn reason_name(reason: u8) -> &'static str {
    match reason {
        REASON_NONE => "none",
        REASON_NO_SUPPORT => "no_support",
        REASON_OFF_SURFACE => "off_surface",
        REASON_FLAT => "flat",
        REASON_TOO_LARGE => "too_large",
        REASON_OUT_OF_RANGE => "out_of_range",
        REASON_UNDER_SURFACE => "under_surface",
        _ => "invalid",
    }
}

/// Axis-aligned pixel box, `x0..x1` by `y0..y1` (end exclusive).
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    ZeroCopySend,
    bytemuck::Pod,
    bytemuck::Zeroable,
    serde::Serialize,
    serde::Deserialize,
)]
#[repr(C)]
#[type_name("depthflow::PixelBox")]
pub struct PixelBox {
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
}

impl PixelBox {
    pub fn width(&self) -> u32 {
        self.x1.saturating_sub(self.x0)
    }
    pub fn height(&self) -> u32 {
        self.y1.saturating_sub(self.y0)
    }
    pub fn area(&self) -> u64 {
        self.width() as u64 * self.height() as u64
    }
    /// Intersection over union of two boxes.
    pub fn iou(&self, o: &PixelBox) -> f64 {
        let ix = self.x1.min(o.x1).saturating_sub(self.x0.max(o.x0)) as u64;
        let iy = self.y1.min(o.y1).saturating_sub(self.y0.max(o.y0)) as u64;
        let inter = ix * iy;
        let union = self.area() + o.area() - inter;
        if union == 0 {
            0.0
        } else {
            inter as f64 / union as f64
        }
    }
    fn check(&self, width: u32, height: u32) -> Result<(), String> {
        if self.x0 > self.x1 || self.y0 > self.y1 || self.x1 > width || self.y1 > height {
            return Err(format!("box {self:?} outside {width}x{height}"));
        }
        Ok(())
    }
}

/// One row of the segment table. Labels in the label image are `index + 1`.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("depthflow::SegmentRecord")]
pub struct SegmentRecord {
    /// [`SEGMENT_PLANE`], [`SEGMENT_OBJECT`] or [`SEGMENT_STRUCTURE`].
    pub kind: u8,
    /// For structure: why (`REASON_*`); 0 otherwise.
    pub reason: u8,
    pub reserved: [u8; 2],
    /// For objects and structure: label of the supporting plane (0 = none). For planes: 0.
    pub support: u32,
    pub pixel_count: u32,
    /// Box of the segment's pixels. An object's box runs on to the image's edge across a
    /// band without depth readings between them (a Kinect's border band), where the image's
    /// edge cuts the object.
    pub bbox: PixelBox,
    /// Mean of the segment's 3-D points, metres, camera frame (x right, y down, z forward).
    pub centroid: [f32; 3],
    /// Size of the axis-aligned 3-D bounding box of the points, metres.
    pub extent: [f32; 3],
    /// For planes: `n·p + d = 0` with unit `n` pointing towards the camera. Zero for objects.
    pub plane: [f32; 4],
    /// For objects and structure with a support: how far its highest point lies above the
    /// supporting plane, metres. 0 otherwise.
    pub height_m: f32,
}

/// User header of the segments edge; payload: `[u16]` label image (0 = none, k = segment k-1).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("depthflow::SegmentsHeader")]
pub struct SegmentsHeader {
    pub frame: FrameHeader,
    pub count: u32,
    pub reserved: u32,
    pub segments: [SegmentRecord; MAX_SEGMENTS],
}

impl Default for SegmentsHeader {
    fn default() -> Self {
        Self {
            frame: FrameHeader::default(),
            count: 0,
            reserved: 0,
            segments: [SegmentRecord::default(); MAX_SEGMENTS],
        }
    }
}

impl SegmentsHeader {
    /// Stores the table (rows beyond [`MAX_SEGMENTS`] are left out; the segment stage keeps
    /// the largest ones first).
    pub fn set_segments(&mut self, rows: &[SegmentRecord]) {
        let n = rows.len().min(MAX_SEGMENTS);
        self.segments[..n].copy_from_slice(&rows[..n]);
        self.segments[n..].fill(SegmentRecord::default());
        self.count = n as u32;
    }

    /// The valid rows (after [`EdgeHeader::validate`]; clamped regardless).
    pub fn segments(&self) -> &[SegmentRecord] {
        &self.segments[..(self.count as usize).min(MAX_SEGMENTS)]
    }

    /// Checks that every label in `labels` names a row. O(pixels); called by receivers that
    /// index the table by label.
    pub fn validate_labels(&self, labels: &[u16]) -> Result<(), ContractError> {
        let count = self.count;
        match labels.iter().position(|&l| l as u32 > count) {
            None => Ok(()),
            Some(pixel) => Err(ContractError::Label {
                label: labels[pixel],
                pixel,
                count,
            }),
        }
    }
}

impl EdgeHeader for SegmentsHeader {
    fn frame(&self) -> &FrameHeader {
        &self.frame
    }
    fn frame_mut(&mut self) -> &mut FrameHeader {
        &mut self.frame
    }
    fn validate(&self, payload_len: usize) -> Result<(), ContractError> {
        self.frame.validate_depth(payload_len)?;
        if self.count as usize > MAX_SEGMENTS {
            return Err(ContractError::SegmentCount {
                found: self.count,
                max: MAX_SEGMENTS,
            });
        }
        let (w, h) = (self.frame.width, self.frame.height);
        for (index, s) in self.segments().iter().enumerate() {
            let fail = |reason: String| ContractError::Segment { index, reason };
            if !matches!(s.kind, SEGMENT_PLANE | SEGMENT_OBJECT | SEGMENT_STRUCTURE) {
                return Err(fail(format!("kind {}", s.kind)));
            }
            if (s.kind == SEGMENT_STRUCTURE) != (s.reason != REASON_NONE) || s.reason > REASON_MAX {
                return Err(fail(format!("reason {} for kind {}", s.reason, s.kind)));
            }
            s.bbox.check(w, h).map_err(fail)?;
            if s.support > self.count {
                return Err(fail(format!("support {} > count", s.support)));
            }
            let finite = s
                .centroid
                .iter()
                .chain(&s.extent)
                .chain(&s.plane)
                .chain(std::iter::once(&s.height_m))
                .all(|v| v.is_finite());
            if !finite {
                return Err(fail("non-finite geometry".into()));
            }
        }
        Ok(())
    }
}

/// Family ids of the descriptor layout.
pub const FAMILY_GRADIENT: u32 = 1;
pub const FAMILY_LBP: u32 = 2;
pub const FAMILY_SHAPE: u32 = 3;
pub const FAMILY_SIZE: u32 = 4;
pub const FAMILY_KPCA: u32 = 5;

/// `len` values starting at `start` of each vector belong to `family`.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("depthflow::FamilyRange")]
pub struct FamilyRange {
    pub family: u32,
    pub start: u32,
    pub len: u32,
}

/// Which segment a vector or detection belongs to, with what downstream needs to report it.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("depthflow::SegmentRef")]
pub struct SegmentRef {
    /// Label of the segment in the frame's label image.
    pub label: u32,
    pub pixel_count: u32,
    pub bbox: PixelBox,
    pub centroid: [f32; 3],
    pub extent: [f32; 3],
    /// How far the segment's descriptor lies from the model's training data: the distance to
    /// the nearest training descriptor over the model's novelty radius, so above 1 it is
    /// farther out than all but a fraction of the training points are from their own nearest
    /// neighbour (see the reduce crate). Set by the reduce stage; 0 before it.
    pub novelty: f32,
}

/// User header of the descriptors and embeddings edges; payload `[f32]` of `count * dim`,
/// row-major, row `i` belonging to `records[i]`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("depthflow::VectorsHeader")]
pub struct VectorsHeader {
    pub frame: FrameHeader,
    pub count: u32,
    pub dim: u32,
    pub family_count: u32,
    pub reserved: u32,
    pub layout: [FamilyRange; MAX_FAMILIES],
    pub records: [SegmentRef; MAX_SEGMENTS],
}

impl Default for VectorsHeader {
    fn default() -> Self {
        Self {
            frame: FrameHeader::default(),
            count: 0,
            dim: 0,
            family_count: 0,
            reserved: 0,
            layout: [FamilyRange::default(); MAX_FAMILIES],
            records: [SegmentRef::default(); MAX_SEGMENTS],
        }
    }
}

impl VectorsHeader {
    /// Stores the rows' segment references, the vector dimension and the family layout.
    pub fn set_records(&mut self, records: &[SegmentRef], dim: usize, layout: &[FamilyRange]) {
        let n = records.len().min(MAX_SEGMENTS);
        self.records[..n].copy_from_slice(&records[..n]);
        self.records[n..].fill(SegmentRef::default());
        self.count = n as u32;
        self.dim = dim as u32;
        let f = layout.len().min(MAX_FAMILIES);
        self.layout[..f].copy_from_slice(&layout[..f]);
        self.layout[f..].fill(FamilyRange::default());
        self.family_count = f as u32;
    }

    pub fn records(&self) -> &[SegmentRef] {
        &self.records[..(self.count as usize).min(MAX_SEGMENTS)]
    }
    pub fn layout(&self) -> &[FamilyRange] {
        &self.layout[..(self.family_count as usize).min(MAX_FAMILIES)]
    }
}

impl EdgeHeader for VectorsHeader {
    fn frame(&self) -> &FrameHeader {
        &self.frame
    }
    fn frame_mut(&mut self) -> &mut FrameHeader {
        &mut self.frame
    }
    fn validate(&self, payload_len: usize) -> Result<(), ContractError> {
        self.frame.validate()?;
        if self.count as usize > MAX_SEGMENTS {
            return Err(ContractError::SegmentCount {
                found: self.count,
                max: MAX_SEGMENTS,
            });
        }
        if self.dim > MAX_VECTOR_DIM || (self.dim == 0 && self.count > 0) {
            return Err(ContractError::VectorDim(self.dim));
        }
        if self.family_count as usize > MAX_FAMILIES {
            return Err(ContractError::Layout(format!(
                "{} families > {MAX_FAMILIES}",
                self.family_count
            )));
        }
        for f in self.layout() {
            if f.start as u64 + f.len as u64 > self.dim as u64 {
                return Err(ContractError::Layout(format!(
                    "family {} range {}+{} beyond dim {}",
                    f.family, f.start, f.len, self.dim
                )));
            }
        }
        for (index, r) in self.records().iter().enumerate() {
            r.bbox
                .check(self.frame.width, self.frame.height)
                .map_err(|reason| ContractError::Segment { index, reason })?;
        }
        expect_len(payload_len, self.count as usize * self.dim as usize)
    }
}

/// One detection. `class_id` -1 means "unknown": not named (novel, outside its class's
/// sizes, background, or a score below the published threshold).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("depthflow::Detection")]
pub struct Detection {
    pub label: u32,
    pub class_id: i32,
    /// Probability that the detection is an object of class `best_class` (calibrated when
    /// the model has a calibration; see the classify crate). With `class_id` -1 it is the
    /// score of the class it was not named.
    pub score: f32,
    /// Class score of the winner minus that of the runner-up (the classifier's own scale).
    pub margin: f32,
    pub bbox: PixelBox,
    pub centroid: [f32; 3],
    pub extent: [f32; 3],
    /// [`SegmentRef::novelty`] of the segment; above 1 the classify stage calls it unknown
    /// (`class_id` -1) whatever its best score.
    pub novelty: f32,
    /// The classifier's best class, also when the detection is not named (-1: none).
    pub best_class: i32,
    /// The classifier's own score of `best_class` before calibration.
    pub raw_score: f32,
    pub class_name: [u8; CLASS_NAME_LEN],
}

impl Default for Detection {
    fn default() -> Self {
        Self {
            label: 0,
            class_id: -1,
            score: 0.0,
            margin: 0.0,
            bbox: PixelBox::default(),
            centroid: [0.0; 3],
            extent: [0.0; 3],
            novelty: 0.0,
            best_class: -1,
            raw_score: 0.0,
            class_name: [0; CLASS_NAME_LEN],
        }
    }
}

impl Detection {
    pub fn class_name(&self) -> String {
        read_fixed_str(&self.class_name)
    }
    pub fn set_class_name(&mut self, name: &str) {
        write_fixed_str(&mut self.class_name, name);
    }
    pub fn validate(&self, width: u32, height: u32) -> Result<(), String> {
        self.bbox.check(width, height)?;
        if !(self.score.is_finite() && self.margin.is_finite() && self.raw_score.is_finite()) {
            return Err("non-finite score".into());
        }
        if self.class_id < -1 || self.best_class < -1 {
            return Err(format!(
                "class {} / best class {} below -1",
                self.class_id, self.best_class
            ));
        }
        if !(self.novelty.is_finite() && self.novelty >= 0.0) {
            return Err(format!(
                "novelty {} is not a finite value >= 0",
                self.novelty
            ));
        }
        if !self
            .centroid
            .iter()
            .chain(&self.extent)
            .all(|v| v.is_finite())
        {
            return Err("non-finite geometry".into());
        }
        Ok(())
    }
}

/// User header of the detections edge; payload `[Detection]` of `count`.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("depthflow::DetectionsHeader")]
pub struct DetectionsHeader {
    pub frame: FrameHeader,
    pub count: u32,
    pub reserved: u32,
}

impl EdgeHeader for DetectionsHeader {
    fn frame(&self) -> &FrameHeader {
        &self.frame
    }
    fn frame_mut(&mut self) -> &mut FrameHeader {
        &mut self.frame
    }
    fn validate(&self, payload_len: usize) -> Result<(), ContractError> {
        self.frame.validate()?;
        if self.count as usize > MAX_SEGMENTS {
            return Err(ContractError::SegmentCount {
                found: self.count,
                max: MAX_SEGMENTS,
            });
        }
        expect_len(payload_len, self.count as usize)
    }
}

/// Validates a detections sample completely (header and each element).
pub fn validate_detections(h: &DetectionsHeader, d: &[Detection]) -> Result<(), ContractError> {
    h.validate(d.len())?;
    for (index, det) in d.iter().enumerate() {
        det.validate(h.frame.width, h.frame.height)
            .map_err(|reason| ContractError::Detection { index, reason })?;
    }
    Ok(())
}

/// One object of a synthetic frame's ground truth.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("depthflow::GroundTruthObject")]
pub struct GroundTruthObject {
    /// Value of this object's pixels in the instance image.
    pub instance: u32,
    pub class_id: i32,
    pub bbox: PixelBox,
    /// 3-D box: centre (camera frame, metres), size, and yaw about the supporting plane normal.
    pub center: [f32; 3],
    pub size: [f32; 3],
    pub yaw: f32,
    pub reserved: u32,
    pub class_name: [u8; CLASS_NAME_LEN],
}

impl Default for GroundTruthObject {
    fn default() -> Self {
        Self {
            instance: 0,
            class_id: -1,
            bbox: PixelBox::default(),
            center: [0.0; 3],
            size: [0.0; 3],
            yaw: 0.0,
            reserved: 0,
            class_name: [0; CLASS_NAME_LEN],
        }
    }
}

/// Most planes in a ground-truth frame.
pub const MAX_GT_PLANES: usize = 8;

/// User header of the ground-truth side service; payload `[u16]` instance image
/// (0 = background/plane, k = `objects[i].instance`). Joined with frames by `frame.sequence`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("depthflow::GroundTruthHeader")]
pub struct GroundTruthHeader {
    pub frame: FrameHeader,
    pub object_count: u32,
    pub plane_count: u32,
    pub objects: [GroundTruthObject; MAX_SEGMENTS],
    /// `n·p + d = 0`, camera frame; kinds in `plane_kinds` (0 floor, 1 table, 2 wall).
    pub planes: [[f32; 4]; MAX_GT_PLANES],
    pub plane_kinds: [u32; MAX_GT_PLANES],
}

impl Default for GroundTruthHeader {
    fn default() -> Self {
        Self {
            frame: FrameHeader::default(),
            object_count: 0,
            plane_count: 0,
            objects: [GroundTruthObject::default(); MAX_SEGMENTS],
            planes: [[0.0; 4]; MAX_GT_PLANES],
            plane_kinds: [0; MAX_GT_PLANES],
        }
    }
}

impl EdgeHeader for GroundTruthHeader {
    fn frame(&self) -> &FrameHeader {
        &self.frame
    }
    fn frame_mut(&mut self) -> &mut FrameHeader {
        &mut self.frame
    }
    fn validate(&self, payload_len: usize) -> Result<(), ContractError> {
        self.frame.validate_depth(payload_len)?;
        if self.object_count as usize > MAX_SEGMENTS {
            return Err(ContractError::SegmentCount {
                found: self.object_count,
                max: MAX_SEGMENTS,
            });
        }
        if self.plane_count as usize > MAX_GT_PLANES {
            return Err(ContractError::SegmentCount {
                found: self.plane_count,
                max: MAX_GT_PLANES,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Intrinsics;

    fn frame() -> FrameHeader {
        let mut f = FrameHeader {
            width: 8,
            height: 4,
            ..Default::default()
        };
        f.set_intrinsics(Intrinsics::WASHINGTON);
        f
    }

    #[test]
    fn segments_header_checks_rows_and_labels() {
        let mut h = SegmentsHeader {
            frame: frame(),
            count: 1,
            ..Default::default()
        };
        h.segments[0] = SegmentRecord {
            kind: SEGMENT_OBJECT,
            pixel_count: 2,
            bbox: PixelBox {
                x0: 0,
                y0: 0,
                x1: 2,
                y1: 1,
            },
            ..Default::default()
        };
        assert_eq!(h.validate(32), Ok(()));
        assert!(h.validate(31).is_err());
        let mut labels = vec![0u16; 32];
        labels[0] = 1;
        assert_eq!(h.validate_labels(&labels), Ok(()));
        labels[5] = 2;
        assert!(matches!(
            h.validate_labels(&labels),
            Err(ContractError::Label {
                label: 2,
                pixel: 5,
                ..
            })
        ));
        h.segments[0].bbox.x1 = 9;
        assert!(matches!(h.validate(32), Err(ContractError::Segment { .. })));
        h.count = 65;
        assert!(matches!(
            h.validate(32),
            Err(ContractError::SegmentCount { .. })
        ));
    }

    #[test]
    fn vectors_header_checks_layout_and_length() {
        let mut h = VectorsHeader {
            frame: frame(),
            count: 2,
            dim: 10,
            family_count: 1,
            ..Default::default()
        };
        h.layout[0] = FamilyRange {
            family: FAMILY_GRADIENT,
            start: 0,
            len: 10,
        };
        assert_eq!(h.validate(20), Ok(()));
        assert!(h.validate(19).is_err());
        h.layout[0].len = 11;
        assert!(matches!(h.validate(20), Err(ContractError::Layout(_))));
    }

    #[test]
    fn detections_are_checked_one_by_one() {
        let h = DetectionsHeader {
            frame: frame(),
            count: 1,
            reserved: 0,
        };
        let mut d = Detection::default();
        d.set_class_name("apple");
        assert_eq!(d.class_name(), "apple");
        assert_eq!(validate_detections(&h, &[d]), Ok(()));
        d.score = f32::NAN;
        assert!(validate_detections(&h, &[d]).is_err());
    }

    #[test]
    fn box_iou() {
        let a = PixelBox {
            x0: 0,
            y0: 0,
            x1: 10,
            y1: 10,
        };
        let b = PixelBox {
            x0: 5,
            y0: 0,
            x1: 15,
            y1: 10,
        };
        assert!((a.iou(&b) - 50.0 / 150.0).abs() < 1e-12);
        assert_eq!(a.iou(&a), 1.0);
    }
}
