"""World Action Model backends behind one protocol: reset(prompt), infer(obs) -> ActionChunk."""
