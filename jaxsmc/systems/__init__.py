"""The four systems of the papers, one folder each: the plant and its parts, the designs bound to
that plant, and its scenarios with their dispersions and default gains. A system imports the
core (``jaxsmc.sim``, ``jaxsmc.controllers``, ``jaxsmc.metrics``), never the registry
(``jaxsmc.scenarios``) nor the analyses (docs/architecture.md)."""
