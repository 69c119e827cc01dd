//! Matches between two panoramas in ERP pixels (the centre of column `c`
//! is `x = c + 0.5`), as the matchers make them, other matchers' files
//! import them (`sfm::external`) and tracks and evaluation read them.

/// One correspondence, with a confidence in [0, 1].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PixelMatch {
    pub a: [f32; 2],
    pub b: [f32; 2],
    pub confidence: f32,
}

#[derive(Clone, Debug)]
pub struct PairMatches {
    /// Indices into the capture's image names, `a < b` not required.
    pub a: usize,
    pub b: usize,
    pub matches: Vec<PixelMatch>,
}
