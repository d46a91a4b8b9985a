//! pab-opto measurement files.
