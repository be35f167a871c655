"""Local feature extractor: ResNet-18-style CNN (stem + 3 stages of 2 BasicBlocks) with an FPN (LoFTR's
ResNetFPN_8_2 layout). Outputs the coarse map F^ at 1/8 (coarse_dim) and the fine map F- at 1/2 (fine_dim).
All convolutions are bias-free and followed by BatchNorm, except the FPN's last conv of each smoothing block.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from matcher.fusion import ConvAct, fold_conv_bn


def conv1x1(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 1, stride=stride, bias=False)


def conv3x3(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)


class BasicBlock(nn.Module):
    """conv3x3-BN-ReLU-conv3x3-BN + shortcut (1x1 conv + BN when the shape changes), then ReLU."""

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = conv3x3(cin, cout, stride)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = conv3x3(cout, cout)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample = (
            None if stride == 1 and cin == cout else nn.Sequential(conv1x1(cin, cout, stride), nn.BatchNorm2d(cout))
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        if self.downsample is not None:
            x = self.downsample(x)
        return F.relu(x + y)


def _smooth(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(conv3x3(cin, cin), nn.BatchNorm2d(cin), nn.LeakyReLU(), conv3x3(cin, cout))


def _up2(x: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=True)


class ResNetFPN(nn.Module):
    """[B,1,H,W] in [0,1] -> (coarse [B,coarse_dim,H/8,W/8], fine [B,fine_dim,H/2,W/2])."""

    def __init__(self, stem_dim: int, widths: tuple[int, int, int], coarse_dim: int, fine_dim: int) -> None:
        super().__init__()
        w1, w2, w3 = widths
        self.stem = nn.Sequential(
            nn.Conv2d(1, stem_dim, 7, stride=2, padding=3, bias=False), nn.BatchNorm2d(stem_dim), nn.ReLU(inplace=True)
        )
        self.layer1 = nn.Sequential(BasicBlock(stem_dim, w1, 1), BasicBlock(w1, w1, 1))  # 1/2
        self.layer2 = nn.Sequential(BasicBlock(w1, w2, 2), BasicBlock(w2, w2, 1))  # 1/4
        self.layer3 = nn.Sequential(BasicBlock(w2, w3, 2), BasicBlock(w3, w3, 1))  # 1/8
        self.out3 = conv1x1(w3, coarse_dim)
        self.out2 = conv1x1(w2, coarse_dim)
        self.smooth2 = _smooth(coarse_dim, w2)
        self.out1 = conv1x1(w1, w2)
        self.smooth1 = _smooth(w2, fine_dim)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x1 = self.layer1(self.stem(x))
        x2 = self.layer2(x1)
        x3 = self.layer3(x2)
        p3 = self.out3(x3)
        p2 = self.smooth2(self.out2(x2) + _up2(p3))
        p1 = self.smooth1(self.out1(x1) + _up2(p2))
        return p3, p1


class FusedBasicBlock(nn.Module):
    """Inference form of ``BasicBlock``: BatchNorms folded, ReLU and the residual add fused into the convs."""

    def __init__(self, block: BasicBlock) -> None:
        super().__init__()
        self.conv1 = ConvAct(fold_conv_bn(block.conv1, block.bn1), "relu")
        self.conv2 = ConvAct(fold_conv_bn(block.conv2, block.bn2), "relu")
        ds = block.downsample
        self.downsample = None if ds is None else ConvAct(fold_conv_bn(ds[0], ds[1]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        return self.conv2(self.conv1(x), residual=shortcut)  # relu(x' + bn2(conv2(.)))


class FusedResNetFPN(nn.Module):
    """Inference copy of a ``ResNetFPN`` (eval statistics folded; not trainable); same outputs up to rounding."""

    def __init__(self, net: ResNetFPN) -> None:
        super().__init__()
        self.stem = ConvAct(fold_conv_bn(net.stem[0], net.stem[1]), "relu")
        self.layers = nn.ModuleList(
            nn.Sequential(*(FusedBasicBlock(b) for b in layer)) for layer in (net.layer1, net.layer2, net.layer3)
        )
        self.out3, self.out2, self.out1 = ConvAct(net.out3), ConvAct(net.out2), ConvAct(net.out1)
        slope2, slope1 = net.smooth2[2].negative_slope, net.smooth1[2].negative_slope
        self.smooth2 = nn.ModuleList(
            [ConvAct(fold_conv_bn(net.smooth2[0], net.smooth2[1]), "leaky_relu", slope2), ConvAct(net.smooth2[3])]
        )
        self.smooth1 = nn.ModuleList(
            [ConvAct(fold_conv_bn(net.smooth1[0], net.smooth1[1]), "leaky_relu", slope1), ConvAct(net.smooth1[3])]
        )
        for p in self.parameters():
            p.requires_grad_(False)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x1 = self.layers[0](self.stem(x))
        x2 = self.layers[1](x1)
        x3 = self.layers[2](x2)
        p3 = self.out3(x3)
        p2 = self.smooth2[1](self.smooth2[0](self.out2(x2, residual=_up2(p3))))
        p1 = self.smooth1[1](self.smooth1[0](self.out1(x1, residual=_up2(p2))))
        return p3, p1
