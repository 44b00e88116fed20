"""dozer_drake: NMPC of a hydraulic bulldozer blade as a Drake system diagram."""
