//! Scan folder readers (WIP)
