//! (in progress) Readers and writers of the scan folder.
