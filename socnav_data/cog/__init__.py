"""D_cog: the Cognitive Activation Dataset's parts (paper section 3, appendix A.2): traversability
polygons drawn by people (frame selection for annotation tools, polygon import), navigation
chain-of-thought from a VLM endpoint (prompt, client, strict parser), and general VQA import."""
