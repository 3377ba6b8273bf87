"""Bundled templates: NAME.off + NAME.json (how it was made); installed as template_descriptor.templates."""
