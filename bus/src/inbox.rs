//! A bounded input queue shared by many sources, in arrival order.
//!
//! A node handles its inputs one at a time in the order they arrived (the coordinator's
//! run log depends on that order), but what arrives is not up to it: one peer flooding one
//! key must neither grow the node's memory nor push other sources' inputs out.
//!
//! So every input is filed under its *source* (the key it arrived on) and charged its
//! size, its key and a fixed overhead. Two limits hold after every push:
//! * a source holds at most `per_source` inputs: beyond that its own oldest is dropped
//!   (a robot's stale status, never another robot's scan);
//! * all sources together hold at most `total_weight` bytes: beyond that the oldest input
//!   of the source holding the *most* inputs (the heaviest among equals) is dropped, so a
//!   flood on one key evicts itself first. (A flood spread over many keys, one input each,
//!   competes with real inputs on equal terms: only authentication stops that.)
//!
//! Dropped inputs are handed back to the caller, to be counted and logged.
//!
//! ```
//! use bus::inbox::{Inbox, InboxLimits};
//! let inbox = Inbox::new(InboxLimits { per_source: 2, total_weight: 1 << 20 });
//! assert!(inbox.push("source-a", 1, 10).is_empty());
//! assert!(inbox.push("source-b", 2, 10).is_empty());
//! assert!(inbox.push("source-a", 3, 10).is_empty());
//! assert_eq!(inbox.push("source-a", 4, 10), vec![("source-a".to_string(), 1)]);
//! assert_eq!(inbox.try_pop(), Some(2)); // arrival order across sources
//! assert_eq!(inbox.try_pop(), Some(3));
//! ```

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::sync::Mutex;

/// Weight charged per input on top of its payload, bytes (keys, bookkeeping).
const OVERHEAD: usize = 256;

/// The two limits (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InboxLimits {
    /// Inputs one source may hold.
    pub per_source: usize,
    /// Payload bytes plus a fixed overhead per input, over all sources.
    pub total_weight: usize,
}

impl Default for InboxLimits {
    /// 1024 inputs per source (a simulator hundreds of times faster than real time sends
    /// bursts of statuses while a decision runs), 64 MiB in all.
    fn default() -> Self {
        Self { per_source: 1024, total_weight: 64 * 1024 * 1024 }
    }
}

#[derive(Debug)]
struct Entry<T> {
    source: String,
    weight: usize,
    item: T,
}

#[derive(Debug)]
struct State<T> {
    next: u64,
    /// Arrival number → input.
    items: BTreeMap<u64, Entry<T>>,
    /// Source → its inputs' arrival numbers, oldest first, and their weight.
    sources: HashMap<String, (VecDeque<u64>, usize)>,
    /// (inputs, weight, source), to find the source to evict from.
    by_load: BTreeSet<(usize, usize, String)>,
    weight: usize,
}

impl<T> State<T> {
    fn reweigh(&mut self, source: &str, old: (usize, usize), new: (usize, usize)) {
        self.by_load.remove(&(old.0, old.1, source.to_string()));
        if new.0 > 0 {
            self.by_load.insert((new.0, new.1, source.to_string()));
        }
    }

    /// Removes the oldest input of `source`.
    fn drop_oldest(&mut self, source: &str) -> Option<(String, T)> {
        let (queue, w) = self.sources.get_mut(source)?;
        let old = (queue.len(), *w);
        let id = queue.pop_front()?;
        let entry = self.items.remove(&id)?;
        *w -= entry.weight;
        let new = (queue.len(), *w);
        if queue.is_empty() {
            self.sources.remove(source);
        }
        self.reweigh(source, old, new);
        self.weight -= entry.weight;
        Some((entry.source, entry.item))
    }
}

/// The queue (see the module docs). Share it behind an `Arc`.
#[derive(Debug)]
pub struct Inbox<T> {
    limits: InboxLimits,
    state: Mutex<State<T>>,
    notify: tokio::sync::Notify,
}

impl<T> Inbox<T> {
    /// An empty queue with these limits.
    pub fn new(limits: InboxLimits) -> Self {
        Self {
            limits: InboxLimits { per_source: limits.per_source.max(1), ..limits },
            state: Mutex::new(State {
                next: 0,
                items: BTreeMap::new(),
                sources: HashMap::new(),
                by_load: BTreeSet::new(),
                weight: 0,
            }),
            notify: tokio::sync::Notify::new(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State<T>> {
        self.state.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Files `item` of `bytes` under `source`; returns the inputs dropped to make room
    /// (possibly `item` itself, when it alone exceeds the total).
    pub fn push(&self, source: &str, item: T, bytes: usize) -> Vec<(String, T)> {
        let mut dropped = Vec::new();
        {
            let mut st = self.lock();
            // The key is stored with the input (and indexed): charged too.
            let weight = bytes.saturating_add(OVERHEAD).saturating_add(4 * source.len());
            let id = st.next;
            st.next += 1;
            st.items.insert(id, Entry { source: source.to_string(), weight, item });
            let (old, new, len) = {
                let (queue, w) = st.sources.entry(source.to_string()).or_default();
                let old = (queue.len(), *w);
                queue.push_back(id);
                *w += weight;
                ((old), (queue.len(), *w), queue.len())
            };
            st.reweigh(source, old, new);
            st.weight += weight;
            if len > self.limits.per_source
                && let Some(d) = st.drop_oldest(source)
            {
                dropped.push(d);
            }
            while st.weight > self.limits.total_weight {
                let Some((_, _, heaviest)) = st.by_load.last().cloned() else { break };
                match st.drop_oldest(&heaviest) {
                    Some(d) => dropped.push(d),
                    None => break,
                }
            }
        }
        self.notify.notify_one();
        dropped
    }

    /// The oldest input, if any.
    pub fn try_pop(&self) -> Option<T> {
        let mut st = self.lock();
        let (&id, _) = st.items.first_key_value()?;
        let source = st.items.get(&id).map(|e| e.source.clone())?;
        // The oldest input overall is the oldest of its source.
        st.drop_oldest(&source).map(|(_, item)| item)
    }

    /// Waits for the oldest input.
    pub async fn pop(&self) -> T {
        loop {
            let notified = self.notify.notified();
            if let Some(item) = self.try_pop() {
                return item;
            }
            notified.await;
        }
    }

    /// Inputs waiting.
    pub fn len(&self) -> usize {
        self.lock().items.len()
    }

    /// Whether nothing waits.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Weight held (payload bytes plus overhead).
    pub fn weight(&self) -> usize {
        self.lock().weight
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flood_on_one_key_evicts_itself_and_stays_bounded() {
        let inbox = Inbox::new(InboxLimits { per_source: 1000, total_weight: 10 << 20 });
        assert!(inbox.push("source-b", 0usize, 20_000).is_empty());
        let mut dropped = 0;
        for i in 1..=1000 {
            let d = inbox.push("source-a", i, 1 << 20);
            assert!(d.iter().all(|(k, _)| k == "source-a"), "{d:?}");
            dropped += d.len();
        }
        assert!(inbox.weight() <= 10 << 20);
        assert!(dropped >= 990, "{dropped}");
        assert_eq!(inbox.try_pop(), Some(0), "the other robot's scan survived, first");
    }

    #[test]
    fn many_tiny_inputs_on_many_keys_stay_bounded() {
        let inbox = Inbox::new(InboxLimits { per_source: 4, total_weight: 1 << 20 });
        for i in 0..100_000usize {
            inbox.push(&format!("source-{}", i % 5_000), i, 16);
        }
        assert!(inbox.weight() <= 1 << 20 && inbox.len() <= 4_096, "{}", inbox.len());
    }
}
