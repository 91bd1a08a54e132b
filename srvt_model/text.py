"""Language: CLIP RN50 text tower when open_clip and its weights are available locally, otherwise a
small trainable transformer over a byte tokenizer (or CLIP's tokenizer when open_clip is
installed). Both return per-token features (B, L, D) and a validity mask (B, L), like RVT's 77
CLIP tokens. Nothing here downloads anything.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

CONTEXT_LENGTH = 77


@dataclass(frozen=True)
class TextConfig:
    encoder: str = "auto"  # "auto" (CLIP if available, else small), "clip", "small"
    clip_weights: str | None = None  # local open_clip RN50 checkpoint (e.g. openai RN50 .pt)
    context_length: int = CONTEXT_LENGTH
    width: int = 128  # small encoder width
    layers: int = 2  # small encoder depth
    heads: int = 4


def open_clip_available() -> bool:
    return importlib.util.find_spec("open_clip") is not None


class ByteTokenizer:
    """UTF-8 bytes -> ids (pad 0, bytes 1..256, BOS 257, EOS 258), padded/truncated to a context."""

    vocab_size = 259
    pad_id, bos_id, eos_id = 0, 257, 258

    def __init__(self, context_length: int = CONTEXT_LENGTH) -> None:
        self.context_length = context_length

    def __call__(self, texts: list[str]) -> torch.Tensor:
        out = torch.zeros(len(texts), self.context_length, dtype=torch.long)
        for i, text in enumerate(texts):
            ids = [self.bos_id] + [b + 1 for b in text.lower().encode("utf-8")][: self.context_length - 2] + [self.eos_id]
            out[i, : len(ids)] = torch.tensor(ids)
        return out


class SmallTextEncoder(nn.Module):
    """Trainable token embedding + positional embedding + pre-norm transformer. ids (B, L) -> (B, L, width)."""

    def __init__(self, config: TextConfig, vocab_size: int) -> None:
        super().__init__()
        self.embed = nn.Embedding(vocab_size, config.width, padding_idx=0)
        self.pos = nn.Parameter(torch.randn(config.context_length, config.width) * 0.02)
        layer = nn.TransformerEncoderLayer(config.width, config.heads, 4 * config.width, dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.blocks = nn.TransformerEncoder(layer, config.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(config.width)
        self.out_dim = config.width
        self.trainable = True

    def forward(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        valid = ids != 0
        x = self.embed(ids) + self.pos[: ids.shape[1]]
        x = self.blocks(x, src_key_padding_mask=~valid)
        return self.norm(x), valid


class ClipTextEncoder(nn.Module):
    """Frozen open_clip RN50 text tower from a local checkpoint; per-token features after ln_final."""

    def __init__(self, config: TextConfig) -> None:
        super().__init__()
        import open_clip  # optional dependency, checked by the caller

        if not config.clip_weights or not Path(config.clip_weights).is_file():
            raise FileNotFoundError(f"CLIP RN50 weights not found: {config.clip_weights!r}")
        model = open_clip.create_model("RN50", pretrained=config.clip_weights)
        self.token_embedding = model.token_embedding
        self.positional_embedding = model.positional_embedding
        self.transformer = model.transformer
        self.ln_final = model.ln_final
        self.register_buffer("attn_mask", model.attn_mask, persistent=False)
        self.out_dim = model.ln_final.normalized_shape[0]
        self.trainable = False
        self.requires_grad_(False)

    @torch.no_grad()
    def forward(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.token_embedding(ids) + self.positional_embedding[: ids.shape[1]]
        x = self.transformer(x, attn_mask=self.attn_mask[: ids.shape[1], : ids.shape[1]])
        return self.ln_final(x), ids != 0


class InstructionEncoder(nn.Module):
    """Tokenizer + encoder with a per-instruction cache (token ids always; embeddings when frozen)."""

    def __init__(self, config: TextConfig = TextConfig()) -> None:
        super().__init__()
        use_clip = config.encoder == "clip" or (
            config.encoder == "auto" and open_clip_available() and config.clip_weights and Path(config.clip_weights).is_file())
        if config.encoder not in ("auto", "clip", "small"):
            raise ValueError(f"text encoder must be 'auto', 'clip' or 'small', got {config.encoder!r}")
        if use_clip:
            if not open_clip_available():
                raise ImportError("text encoder 'clip' needs the open_clip package (pip install open_clip_torch)")
            import open_clip

            self.tokenize = lambda texts: open_clip.tokenize(texts, context_length=config.context_length)
            self.encoder: nn.Module = ClipTextEncoder(config)
        else:
            if open_clip_available():
                import open_clip

                tokenizer = open_clip.get_tokenizer("RN50")
                self.tokenize = lambda texts: tokenizer(texts, context_length=config.context_length)
                vocab = tokenizer.vocab_size
            else:
                self.tokenize = ByteTokenizer(config.context_length)
                vocab = ByteTokenizer.vocab_size
            self.encoder = SmallTextEncoder(config, vocab)
        self.out_dim = self.encoder.out_dim
        self._ids: dict[str, torch.Tensor] = {}
        self._features: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}

    def token_ids(self, texts: list[str]) -> torch.Tensor:
        """list of B instructions -> (B, L) token ids (cached per instruction)."""
        missing = [t for t in dict.fromkeys(texts) if t not in self._ids]
        if missing:
            for t, ids in zip(missing, self.tokenize(missing)):
                self._ids[t] = ids
        return torch.stack([self._ids[t] for t in texts])

    def forward(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, L) token ids -> features (B, L, D) and validity mask (B, L)."""
        return self.encoder(ids)

    def encode(self, texts: list[str], device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
        """Instructions -> (features, mask); frozen encoders' outputs are cached per instruction."""
        ids = self.token_ids(texts).to(device)
        if self.encoder.trainable:
            return self(ids)
        missing = [t for t in dict.fromkeys(texts) if t not in self._features]
        if missing:
            feats, valid = self(self.token_ids(missing).to(device))
            for t, f, v in zip(missing, feats, valid):
                self._features[t] = (f, v)
        return (torch.stack([self._features[t][0].to(device) for t in texts]),
                torch.stack([self._features[t][1].to(device) for t in texts]))
