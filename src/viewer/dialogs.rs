//! File dialogs behind a seam: rfd in the real app, fixed answers in tests (rfd cannot run headless).

use std::path::PathBuf;

pub trait Dialogs {
    fn pick_folder(&mut self, title: &str) -> Option<PathBuf>;
    fn pick_file(&mut self, title: &str, extensions: &[&str]) -> Option<PathBuf>;
    fn save_file(&mut self, title: &str, default_name: &str) -> Option<PathBuf>;
}

/// Native dialogs (XDG portal or zenity on Linux).
pub struct NativeDialogs;

impl Dialogs for NativeDialogs {
    fn pick_folder(&mut self, title: &str) -> Option<PathBuf> {
        rfd::FileDialog::new().set_title(title).pick_folder()
    }
    fn pick_file(&mut self, title: &str, extensions: &[&str]) -> Option<PathBuf> {
        rfd::FileDialog::new().set_title(title).add_filter("model", extensions).pick_file()
    }
    fn save_file(&mut self, title: &str, default_name: &str) -> Option<PathBuf> {
        rfd::FileDialog::new()
            .set_title(title)
            .set_file_name(default_name)
            .add_filter("figure", &["png", "svg"])
            .save_file()
    }
}

/// Answers every dialog with the next queued path (None when the queue is empty: "cancelled").
#[derive(Default)]
pub struct QueuedDialogs(pub std::collections::VecDeque<PathBuf>);

impl Dialogs for QueuedDialogs {
    fn pick_folder(&mut self, _: &str) -> Option<PathBuf> {
        self.0.pop_front()
    }
    fn pick_file(&mut self, _: &str, _: &[&str]) -> Option<PathBuf> {
        self.0.pop_front()
    }
    fn save_file(&mut self, _: &str, _: &str) -> Option<PathBuf> {
        self.0.pop_front()
    }
}
