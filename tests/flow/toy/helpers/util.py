def combine(*parts: str) -> str:
    return "+".join(parts)
