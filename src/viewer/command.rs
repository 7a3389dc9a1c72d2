//! One command enum feeds the menus, the keyboard shortcuts and the panels' buttons; the app applies them in
//! one place after drawing.

use super::state::PanelKind;
use std::path::PathBuf;

/// The keyboard shortcuts, as the help overlay (`?`) lists them; `ViewerApp::keyboard` maps the keys.
pub const SHORTCUTS: [(&str, &str); 6] = [
    ("Left / Right", "previous / next frame"),
    ("Shift + Left / Right", "ten frames back / on"),
    ("Home / End", "first / last frame"),
    ("Space", "play / pause"),
    ("?", "this list"),
    ("Esc", "close this list"),
];

#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    /// Move by this many frames (←/→, Shift ×10).
    Step(i64),
    SetFrame(usize),
    TogglePlay,
    /// Show or hide the keyboard shortcuts (`?`).
    ToggleHelp,
    SelectAzimuth(usize),
    /// Mark a pixel (row, column) of the patch, in the patch panel and the 3-D scene (None: unmark).
    PickPatchPixel(Option<(usize, usize)>),
    /// The 3-D scene's camera after a drag, a scroll or a view button.
    SetSceneCamera(crate::viewer::scene::Camera),
    SetSceneOptions(crate::viewer::scene::SceneOptions),
    /// Turn the 3-D scene around continuously (and measure the window's frame rate while it does).
    ToggleSceneSpin,
    /// Set the shared colour range from the current scan (one shot; the range stays locked afterwards).
    AutoRange,
    ToggleCartesian,
    /// A parameter changed: re-predict the current frame.
    ParamsChanged,
    /// Re-localize the current frame with the current parameters (before/after shown).
    Relocalize,
    ComputeSlices,
    /// Add or remove a DoF pair of the 2-D cost slices (computed with the next slices).
    ToggleSlicePair((usize, usize)),
    /// Slice x, y and yaw on the model instead of the planar warp (with the next slices).
    ToggleSlicesOnModel,
    /// Cancel the current frame job (prediction, slices, re-localization).
    CancelFrameJob,
    CancelTracker,
    /// Export a panel: to this path, or through a save dialog when None.
    Export(PanelKind, Option<PathBuf>),
    OpenData,
    /// Open this sequence of the data root (the sequence picker).
    OpenSequence(String),
    /// Show a `drlisa localize` output folder's records instead of localizing: from this folder, or through a
    /// dialog when None.
    OpenResults(Option<PathBuf>),
    /// Draw a second output folder's errors and trajectory of the sequence beside the shown ones: this folder, or
    /// one from a dialog when None.
    OpenComparison(Option<PathBuf>),
    OpenMap,
    OpenModel,
    /// Pick the model of the planar warp's z, roll, pitch stage (`view --out-of-plane-model`).
    OpenOutOfPlaneModel,
    /// Solve z, roll, pitch with the main model again.
    ClearOutOfPlaneModel,
    /// Replace the localization settings with a preset's (the measured scans' filter is kept).
    UsePreset(crate::localize::Preset),
    /// Write the localization configuration as the JSON `drlisa localize --config` reads: to this path, or
    /// through a save dialog when None.
    SaveConfig(Option<PathBuf>),
    /// Read such a file (laid over the `best` preset, as `localize --config` does): from this path, or through
    /// an open dialog when None.
    LoadConfig(Option<PathBuf>),
}
