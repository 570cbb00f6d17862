//! Grasp representations (SPEC §2). Written by the lead.
