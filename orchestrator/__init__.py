"""cmgsim orchestrator: builds, wires and steps the CMG FMUs with fmpy; the CLI sits on top."""
