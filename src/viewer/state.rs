//! The viewer's persisted settings (serde defaults, so an old or partial file still loads) and the panels' kinds.

use crate::localize::LocalizeConfig;
use crate::radar::FilterConfig;
use crate::viewer::scene::SceneOptions;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Everything the user can tune, saved as JSON in the cache folder whenever it changes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Settings {
    /// Prior, IMFIL, gating and azimuth stride of the background localization and of re-runs.
    pub localize: LocalizeConfig,
    /// Filter of the measured scans (σ, z_q, range crop); the model's normalization is kept.
    pub filter: FilterConfig,
    /// Upper end of the shared, locked colour range of measured and predicted scans (difference: ±).
    pub colour_max: f32,
    pub cartesian: bool,
    /// Samples per 1-D cost slice.
    pub slice_steps: usize,
    /// DoF pairs of the 2-D cost slices (0–5: x, y, z, roll, pitch, yaw) and samples per side.
    pub slice_pairs: Vec<(usize, usize)>,
    pub slice_steps_2d: usize,
    /// Compute x, y and yaw slices on the model too, instead of warping one prediction (for comparison: minutes
    /// instead of seconds).
    pub slices_on_model: bool,
    /// A new prediction shows every n-th azimuth first (about n× sooner), then all of them; 1: all at once.
    /// Default 8: the shipped model predicts 50 azimuths within the 0.25 s a parameter change may take to show
    /// on two cores (docs/viewer.md).
    pub preview_stride: usize,
    /// Size of exported panels, px.
    pub export_width: u32,
    pub export_height: u32,
    /// Frames per second while playing.
    pub play_fps: f32,
    pub last_export_dir: Option<PathBuf>,
    /// What the 3-D scene shows.
    pub scene: SceneOptions,
}

impl Default for Settings {
    fn default() -> Self {
        // The viewer localizes in the background while you browse, with the best configuration measured
        // (≈0.7–0.9 s a frame on two CPU cores). Every part of it is a switch in the parameter panel; the paper's
        // configuration is every box unticked, σ_yaw 0.05° and azimuth stride 1.
        let localize = LocalizeConfig::best();
        Settings {
            localize,
            filter: FilterConfig::default(),
            colour_max: 1.0,
            cartesian: false,
            slice_steps: 11,
            // The paper's pairs of interest: x–y, yaw–x, pitch–z.
            slice_pairs: vec![(0, 1), (5, 0), (4, 2)],
            slice_steps_2d: 7,
            slices_on_model: false,
            preview_stride: 8,
            export_width: 1600,
            export_height: 600,
            play_fps: 4.0,
            last_export_dir: None,
            scene: SceneOptions::default(),
        }
    }
}

impl Settings {
    pub fn path() -> PathBuf {
        crate::runtime::cache_dir().join("viewer-settings.json")
    }

    /// The saved settings, or the defaults when there are none or they do not parse.
    pub fn load() -> (Settings, Option<String>) {
        let p = Self::path();
        match std::fs::read_to_string(&p) {
            Err(_) => (Settings::default(), None),
            Ok(text) => match serde_json::from_str(&text) {
                Ok(s) => (s, None),
                Err(e) => (Settings::default(), Some(format!("{}: ignored ({e})", p.display()))),
            },
        }
    }

    pub fn save(&self) -> Result<(), String> {
        let p = Self::path();
        if let Some(d) = p.parent() {
            std::fs::create_dir_all(d).map_err(|e| format!("{}: {e}", d.display()))?;
        }
        let text = serde_json::to_string_pretty(self).map_err(|e| e.to_string())?;
        std::fs::write(&p, text).map_err(|e| format!("{}: {e}", p.display()))
    }

    /// The localization configuration with this filter.
    pub fn config(&self) -> LocalizeConfig {
        LocalizeConfig { filter: Some(self.filter), ..self.localize }
    }
}

/// The exportable panels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PanelKind {
    Scans,
    Patch,
    Waveform,
    Cost,
    Trajectory,
    Errors,
    Tracking,
    /// The 3-D scene (PNG only: rendered by the GPU).
    Scene,
}

impl PanelKind {
    pub const ALL: [PanelKind; 8] = [
        PanelKind::Scans,
        PanelKind::Patch,
        PanelKind::Waveform,
        PanelKind::Cost,
        PanelKind::Trajectory,
        PanelKind::Errors,
        PanelKind::Tracking,
        PanelKind::Scene,
    ];

    pub fn name(self) -> &'static str {
        match self {
            PanelKind::Scans => "scans",
            PanelKind::Patch => "patch",
            PanelKind::Waveform => "waveform",
            PanelKind::Cost => "cost",
            PanelKind::Trajectory => "trajectory",
            PanelKind::Errors => "errors",
            PanelKind::Tracking => "tracking",
            PanelKind::Scene => "scene",
        }
    }
}
