-- How the values of each scan were calibrated, so every view can say what its numbers are.
--
-- `units` is '1/sr' for absolutely calibrated BSDF values (device scans: the run engine's
-- detector calibration; imports: a beam, reference-standard or explicit-scale calibration, or
-- files that held DSF/BSDF) and 'relative units' for raw detector values kept on purpose.
-- `import_calibration_json` is the import's calibration (formats::pabopto::calibration, JSON
-- tagged by `kind`: as-measured, beam, reference, scale, relative, with its parameters).
-- `content_hash` identifies an import's samples (SHA-256 over each file's angles and values
-- as read), so the same measurement is not imported twice by accident.
-- Models get the units of the scans they were fitted from.
ALTER TABLE scans ADD COLUMN units TEXT NOT NULL DEFAULT '1/sr';
ALTER TABLE scans ADD COLUMN import_calibration_json TEXT;
ALTER TABLE scans ADD COLUMN content_hash TEXT;
CREATE INDEX scans_content_hash ON scans(content_hash) WHERE content_hash IS NOT NULL;
ALTER TABLE models ADD COLUMN units TEXT NOT NULL DEFAULT '1/sr';
