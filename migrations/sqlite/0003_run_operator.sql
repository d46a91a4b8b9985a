-- Who was at the instrument for each run (a scan's runs can have different operators).
ALTER TABLE runs ADD COLUMN operator TEXT;
