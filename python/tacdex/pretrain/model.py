"""Force-based pretraining (3DTacDex): masked local-force prediction + net-force prediction.

One training step on a batch of node features x (B, N, F) with force columns ``fi:fi+3``
(the last three) and the net-force target (B, 3):

1. mask ``int(mask_rate * B * N)`` nodes of the batch (uniform without replacement); their
   force columns are set to ``mask_value`` (-1, published);
2. encode, map with ``encoder_to_decoder`` (Linear 128 -> 128, no bias), decode with one
   GAT layer to F; local-force loss = MSE between the decoded and true force columns of the
   masked nodes;
3. substitute the decoded forces for the masked nodes' forces in the *unmasked* input,
   re-encode, flatten (N x 128) and predict the net force with Linear(N*128, N*128/16) -
   PReLU - Linear(., 3); net-force loss = MSE;
4. loss = w_lf * LF + w_nf * NF ("lf" / "nf" ablations keep one term; "nf" skips masking).

Exact shortcuts of the fast path (``fast_reencode``): the graph has no edges between
sensor blocks, so the re-encoding in step 3 differs from step 2's encoding only in the
blocks holding a masked node; those blocks are recomputed and the others reused (the same
values and the same gradients as re-encoding everything, at a fraction of the cost), and
the decoder runs on those blocks only (its outputs elsewhere are never used).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..models.blas import BlasLinear
from ..models.encoders import gat_feature_dim
from ..models.gat import GATEncoder
from ..tactile import HandLike, as_hand
from .config import ModelConfig, ObjectiveConfig


@dataclass
class StepOutput:
    loss: torch.Tensor
    lf_loss: Optional[torch.Tensor]
    nf_loss: Optional[torch.Tensor]
    mask_index: Optional[torch.Tensor]      # (M,) flat node ids (b * N + n) that were masked
    lf_pred: Optional[torch.Tensor]         # (M, 3) decoded forces of the masked nodes (feature units)
    lf_true: Optional[torch.Tensor]         # (M, 3)
    nf_pred: Optional[torch.Tensor]         # (B, 3)


class ForcePretrainer(nn.Module):
    def __init__(self, model: ModelConfig | None = None, objective: ObjectiveConfig | None = None,
                 edge_index: Optional[torch.Tensor] = None, num_nodes: Optional[int] = None, hand: HandLike = None):
        super().__init__()
        model = model or ModelConfig()
        objective = objective or ObjectiveConfig()
        self.mcfg, self.ocfg = model, objective
        # node width and (unless given) graph and node count are the hand's
        hand = as_hand(hand)
        in_dim = gat_feature_dim(model.feature, hand.feature_layout())
        num_nodes = int(hand.num_taxels) if num_nodes is None else num_nodes
        self.in_dim, self.num_nodes = in_dim, num_nodes
        self.force_cols = slice(in_dim - 3, in_dim)
        self.encoder = GATEncoder(in_dim=in_dim, num_layers=model.num_layers, heads=model.heads,
                                  channels=model.channels, edge_index=edge_index, num_nodes=num_nodes,
                                  backend=model.backend, hand=hand)
        d = self.encoder.out_dim
        self.use_lf = objective.objective in ("lf+nf", "lf")
        self.use_nf = objective.objective in ("lf+nf", "nf")
        if self.use_lf:
            self.encoder_to_decoder = nn.Linear(d, d, bias=False)
            self.decoder = GATEncoder(in_dim=d, num_layers=1, heads=model.decoder_heads, channels=in_dim,
                                      edge_index=self.encoder.edge_index.cpu(), num_nodes=num_nodes,
                                      backend=model.backend, last_activation=False)
            # (with decoder_heads > 1 the heads are concatenated and the force columns are
            # read from the first head, as the published indexing does)
        if model.compile and model.backend == "dense":
            self.encoder.compile_dense()
            if self.use_lf:
                self.decoder.compile_dense()
        if self.use_nf:
            hid = num_nodes * d // 16
            # (BlasLinear: the step's largest products, on the faster of torch's BLAS and OpenBLAS)
            self.nf_head = nn.Sequential(BlasLinear(num_nodes * d, hid), nn.PReLU(), nn.Linear(hid, 3))

    # ------------------------------------------------------------------ pieces
    def sample_mask(self, batch: int, generator: Optional[torch.Generator] = None, device=None) -> torch.Tensor:
        total = batch * self.num_nodes
        m = int(self.ocfg.mask_rate * total)
        return torch.randperm(total, generator=generator)[:m].to(device)

    def apply_mask(self, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        B, N, Fd = x.shape
        flat = x.reshape(B * N, Fd).clone()
        flat[idx, self.force_cols] = self.ocfg.mask_value
        return flat.view(B, N, Fd)

    def _blocks_of(self, idx: torch.Tensor) -> torch.Tensor:
        """Unique flat block ids (b * G + g) holding the masked nodes."""
        return torch.unique(idx // self.encoder.graph.block)

    def decode(self, z: torch.Tensor, idx: torch.Tensor, fast: bool) -> torch.Tensor:
        """Decoded force columns (M, 3) for the masked nodes ``idx``."""
        B, N, D = z.shape
        S = self.encoder.graph.block
        fast = fast and self.mcfg.backend == "dense"
        if fast:
            blocks = self._blocks_of(idx)
            zb = z.reshape(-1, S, D)[blocks]
            rep = self.encoder_to_decoder(zb)
            rec = self.decoder.forward_blocks(rep, blocks % self.encoder.graph.groups)  # (K, S, F)
            pos = torch.searchsorted(blocks, idx // S) * S + idx % S
            return rec.reshape(-1, rec.shape[-1])[pos, self.force_cols]
        rec = self.decoder(self.encoder_to_decoder(z))
        return rec.reshape(B * N, -1)[idx, self.force_cols]

    def reencode(self, x: torch.Tensor, z_masked: torch.Tensor, idx: torch.Tensor, forces: torch.Tensor,
                 fast: bool) -> torch.Tensor:
        """Node embeddings of ``x`` with the masked nodes' forces replaced by ``forces``."""
        B, N, Fd = x.shape
        flat = x.reshape(B * N, Fd)
        fc = self.force_cols
        full_force = flat[:, fc].index_put((idx,), forces.to(flat.dtype))
        x2 = torch.cat([flat[:, :fc.start], full_force, flat[:, fc.stop:]], dim=1)
        if not (fast and self.mcfg.backend == "dense"):
            return self.encoder(x2.view(B, N, Fd))
        # the masked input differs from x2 only at the masked nodes (their forces set to
        # mask_value), so every block without a masked node has the same embedding in both
        S, G = self.encoder.graph.block, self.encoder.graph.groups
        blocks = self._blocks_of(idx)
        zb = self.encoder.forward_blocks(x2.view(-1, S, Fd)[blocks], blocks % G)
        D = z_masked.shape[-1]
        return z_masked.reshape(-1, S, D).index_copy(0, blocks, zb).view(B, N, D)

    # ------------------------------------------------------------------ step
    def forward(self, x: torch.Tensor, net_force: Optional[torch.Tensor] = None,
                generator: Optional[torch.Generator] = None, mask_index: Optional[torch.Tensor] = None,
                fast: Optional[bool] = None) -> StepOutput:
        if fast is None:
            fast = self.ocfg.fast_reencode
        B = x.shape[0]
        zero = x.new_zeros(())
        lf_loss = nf_loss = lf_pred = lf_true = nf_pred = idx = None
        if self.use_lf:
            idx = mask_index if mask_index is not None else self.sample_mask(B, generator, x.device)
            xm = self.apply_mask(x, idx)
            z = self.encoder(xm)
            lf_pred = self.decode(z, idx, fast)
            lf_true = x.reshape(-1, self.in_dim)[idx, self.force_cols]
            lf_loss = F.mse_loss(lf_pred, lf_true)
        if self.use_nf:
            if net_force is None:
                raise ValueError("net-force prediction needs the net_force target (B, 3)")
            if self.use_lf:
                sub = lf_pred.detach() if self.ocfg.detach_substitution else lf_pred
                z2 = self.reencode(x, z, idx, sub, fast)
            else:
                z2 = self.encoder(x)
            nf_pred = self.nf_head(z2.flatten(1))
            nf_loss = F.mse_loss(nf_pred, net_force)
        loss = zero
        if lf_loss is not None:
            loss = loss + self.ocfg.lf_weight * lf_loss
        if nf_loss is not None:
            loss = loss + self.ocfg.nf_weight * nf_loss
        return StepOutput(loss, lf_loss, nf_loss, idx, lf_pred, lf_true, nf_pred)
