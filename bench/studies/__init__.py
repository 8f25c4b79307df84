"""Study files shipped with harpoon-bench: the thesis's own parameter studies (docs/studies.md)."""
