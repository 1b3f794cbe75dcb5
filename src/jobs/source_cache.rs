//! Parsed source rigs kept between jobs: a rig is made once and used many times, so a
//! studio posts the same source with every target.
//!
//! An entry is keyed by the source blob's SHA-256 and by the options that change how a
//! source is read (`skin_mesh`, else the source landmark file's `"mesh"`, and `limits`);
//! the same bytes read the same way give the same
//! [`ParsedSource`], so a hit is exact, never stale. A hit skips fetching the blob (an
//! object-store download when API and worker nodes share S3) and parsing it (the 11k ICT
//! rig's 53 shapes are about 14 MB of morph data). Eviction is least-recently-used, by
//! entry count and by the total size of the cached sources' blobs (the parsed data is
//! about as large as the blob: both hold the same f32 arrays).

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, PoisonError};

use crate::jobs::pipeline::ParsedSource;
use crate::transfer::Options;

/// Sources kept at most, by default (`RIGTRANSFER_SOURCE_CACHE_ENTRIES`).
pub const MAX_ENTRIES: usize = 4;
/// Total blob bytes of the kept sources at most, by default
/// (`RIGTRANSFER_SOURCE_CACHE_BYTES`): a film-resolution rig larger than this is parsed
/// for each job rather than held.
pub const MAX_BYTES: u64 = 512 << 20;

/// The key of a source read with `options` and landmarks that name `landmarks_mesh`
/// (which chooses the skin only when the `skin_mesh` option does not, see
/// [`crate::gltf_io::read_rig_for`]).
#[must_use]
pub fn key(sha256: &str, options: &Options, landmarks_mesh: Option<&str>) -> String {
    let limits = serde_json::to_string(&options.limits).unwrap_or_default();
    let skin = match (&options.skin_mesh, landmarks_mesh) {
        (Some(option), _) => format!("option {option:?}"),
        (None, Some(landmarks)) => format!("landmarks {landmarks:?}"),
        (None, None) => "largest".to_owned(),
    };
    format!("{sha256}|{skin}|{limits}")
}

struct Entry<T> {
    key: String,
    source: Arc<T>,
    bytes: u64,
}

/// A small LRU of parsed sources ([`ParsedSource`] in the worker), shared by a worker's
/// jobs.
pub struct SourceCache<T = ParsedSource> {
    entries: Mutex<VecDeque<Entry<T>>>,
    max_entries: usize,
    max_bytes: u64,
}

impl<T> std::fmt::Debug for SourceCache<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.entries.lock().unwrap_or_else(PoisonError::into_inner).len();
        f.debug_struct("SourceCache").field("entries", &n).finish_non_exhaustive()
    }
}

impl<T> SourceCache<T> {
    /// A cache of at most `max_entries` sources and `max_bytes` of their blobs.
    #[must_use]
    pub fn new(max_entries: usize, max_bytes: u64) -> Self {
        Self { entries: Mutex::new(VecDeque::new()), max_entries, max_bytes }
    }

    /// The source under `key`, now the most recently used, if kept.
    pub fn get(&self, key: &str) -> Option<Arc<T>> {
        let mut entries = self.entries.lock().unwrap_or_else(PoisonError::into_inner);
        let at = entries.iter().position(|e| e.key == key)?;
        let entry = entries.remove(at)?;
        let source = Arc::clone(&entry.source);
        entries.push_front(entry);
        Some(source)
    }

    /// Keeps `source` (read from a blob of `bytes` bytes) as the most recently used,
    /// evicting the least recently used beyond the limits. A source too large for the
    /// whole budget is not kept.
    pub fn insert(&self, key: String, source: Arc<T>, bytes: u64) {
        if bytes > self.max_bytes || self.max_entries == 0 {
            return;
        }
        let mut entries = self.entries.lock().unwrap_or_else(PoisonError::into_inner);
        entries.retain(|e| e.key != key);
        entries.push_front(Entry { key, source, bytes });
        while entries.len() > self.max_entries
            || entries.iter().map(|e| e.bytes).sum::<u64>() > self.max_bytes
        {
            entries.pop_back();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn source() -> Arc<()> {
        Arc::new(())
    }

    #[test]
    fn keeps_the_most_recently_used_within_both_limits() {
        let cache = SourceCache::new(2, 100);
        cache.insert("a".into(), source(), 10);
        cache.insert("b".into(), source(), 10);
        assert!(cache.get("a").is_some(), "a is now the most recent");
        cache.insert("c".into(), source(), 10);
        assert!(cache.get("b").is_none(), "b was the least recently used");
        assert!(cache.get("a").is_some() && cache.get("c").is_some());
        cache.insert("d".into(), source(), 95);
        assert!(cache.get("a").is_none() && cache.get("c").is_none(), "over the byte budget");
        assert!(cache.get("d").is_some());
        cache.insert("huge".into(), source(), 101);
        assert!(cache.get("huge").is_none(), "larger than the whole budget");
        assert!(cache.get("d").is_some(), "and it evicted nothing");
    }

    #[test]
    fn the_key_changes_with_the_options_that_change_reading() {
        let default = Options::default();
        let other_skin = Options { skin_mesh: Some("Body".into()), ..Options::default() };
        let mut tight = Options::default();
        tight.limits.max_vertices /= 2;
        let k = key("abc", &default, None);
        assert_eq!(k, key("abc", &Options { relax_iterations: 3, ..Options::default() }, None));
        assert_ne!(k, key("abd", &default, None));
        assert_ne!(k, key("abc", &other_skin, None));
        assert_ne!(k, key("abc", &tight, None));
        // The landmark file's mesh chooses the skin unless the option does.
        assert_ne!(k, key("abc", &default, Some("Face")));
        assert_ne!(key("abc", &default, Some("Face")), key("abc", &default, Some("Head")));
        assert_eq!(key("abc", &other_skin, None), key("abc", &other_skin, Some("Face")));
        // A mesh named like the option's text is another key.
        assert_ne!(key("abc", &other_skin, None), key("abc", &default, Some("Body")));
    }
}
