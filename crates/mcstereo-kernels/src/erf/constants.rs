//! fdlibm's coefficients and bounds for each width (`s_erf.c`, `s_erff.c`,
//! `e_exp.c`, `e_expf.c`; the values `libm` uses, written as the shortest
//! decimals that give the same floats).

use super::{ErfBounds, ExpBounds, Fdlibm, Ratio};

/// The members that are spelled the same for both widths.
macro_rules! same_for_both_widths {
    ($t:ident) => {
        const FRAC_1_SQRT_2: Self = std::$t::consts::FRAC_1_SQRT_2;
        const ONE: Self = 1.0;
        const TWO: Self = 2.0;
        const HALF: Self = 0.5;
        const EIGHTH: Self = 0.125;
        const EIGHT: Self = 8.0;
        const TAIL_SHIFT: Self = 0.5625;
        const LOG2_E: Self = std::$t::consts::LOG2_E;

        fn to_i32(self) -> i32 {
            self as i32
        }
        fn from_i32(k: i32) -> Self {
            k as Self
        }
        fn abs(self) -> Self {
            $t::abs(self)
        }
        fn is_nan(self) -> bool {
            $t::is_nan(self)
        }
        fn is_sign_negative(self) -> bool {
            $t::is_sign_negative(self)
        }
    };
}

impl Fdlibm for f64 {
    const ERX: Self = 0.8450629115104675;
    const EFX8: Self = 1.0270333367641007;
    const SMALL: Ratio<Self, 5, 6> = Ratio {
        num: [
            0.12837916709551256,
            -0.3250421072470015,
            -0.02848174957559851,
            -0.005770270296489442,
            -2.3763016656650163e-05,
        ],
        den: [
            1.0,
            0.39791722395915535,
            0.0650222499887673,
            0.005081306281875766,
            0.00013249473800432164,
            -3.960228278775368e-06,
        ],
    };
    const NEAR_ONE: Ratio<Self, 7, 7> = Ratio {
        num: [
            -0.0023621185607526594,
            0.41485611868374833,
            -0.3722078760357013,
            0.31834661990116175,
            -0.11089469428239668,
            0.035478304325618236,
            -0.002166375594868791,
        ],
        den: [
            1.0,
            0.10642088040084423,
            0.540397917702171,
            0.07182865441419627,
            0.12617121980876164,
            0.01363708391202905,
            0.011984499846799107,
        ],
    };
    const TAIL_A: Ratio<Self, 8, 9> = Ratio {
        num: [
            -0.009864944034847148,
            -0.6938585727071818,
            -10.558626225323291,
            -62.375332450326006,
            -162.39666946257347,
            -184.60509290671104,
            -81.2874355063066,
            -9.814329344169145,
        ],
        den: [
            1.0,
            19.651271667439257,
            137.65775414351904,
            434.56587747522923,
            645.3872717332679,
            429.00814002756783,
            108.63500554177944,
            6.570249770319282,
            -0.0604244152148581,
        ],
    };
    const TAIL_B: Ratio<Self, 7, 8> = Ratio {
        num: [
            -0.0098649429247001,
            -0.799283237680523,
            -17.757954917754752,
            -160.63638485582192,
            -637.5664433683896,
            -1025.0951316110772,
            -483.5191916086514,
        ],
        den: [
            1.0,
            30.33806074348246,
            325.7925129965739,
            1536.729586084437,
            3199.8582195085955,
            2553.0504064331644,
            474.52854120695537,
            -22.44095244658582,
        ],
    };
    const ERF: ErfBounds = ErfBounds {
        tiny: 0x3e30_0000,
        small: 0x3feb_0000,
        near_one: 0x3ff4_0000,
        tail_split: 0x4006_db6d,
        one: 0x4018_0000,
    };
    const LN2_HI: Self = 0.6931471803691238;
    const LN2_LO: Self = 1.9082149292705877e-10;
    const EXP_P: &'static [Self] = &[
        0.16666666666666602,
        -0.0027777777777015593,
        6.613756321437934e-05,
        -1.6533902205465252e-06,
        4.1381367970572385e-08,
    ];
    const EXP: ExpBounds = ExpBounds {
        far: 0x3ff0_a2b2,
        near: 0x3fd6_2e42,
        tiny: 0x3e30_0000,
    };

    fn below(self, word: u32) -> bool {
        self.abs() < f64::from_bits(u64::from(word) << 32)
    }
    fn truncated(self) -> Self {
        f64::from_bits(self.to_bits() & 0xffff_ffff_0000_0000)
    }
    fn pow2(k: i32) -> Self {
        f64::from_bits((k.wrapping_add(1023) as u64) << 52)
    }
    same_for_both_widths!(f64);
}

impl Fdlibm for f32 {
    const ERX: Self = 0.8450629;
    const EFX8: Self = 1.0270333;
    const SMALL: Ratio<Self, 5, 6> = Ratio {
        num: [
            0.12837917,
            -0.3250421,
            -0.02848175,
            -0.0057702702,
            -2.3763017e-05,
        ],
        den: [
            1.0,
            0.3979172,
            0.06502225,
            0.005081306,
            1.3249474e-04,
            -3.9602282e-06,
        ],
    };
    const NEAR_ONE: Ratio<Self, 7, 7> = Ratio {
        num: [
            -0.0023621186,
            0.4148561,
            -0.37220788,
            0.31834662,
            -0.110894695,
            0.035478305,
            -0.0021663755,
        ],
        den: [
            1.0,
            0.10642088,
            0.54039794,
            0.071828656,
            0.12617122,
            0.013637084,
            0.0119845,
        ],
    };
    const TAIL_A: Ratio<Self, 8, 9> = Ratio {
        num: [
            -0.009864944,
            -0.69385856,
            -10.558626,
            -62.37533,
            -162.39667,
            -184.60509,
            -81.28744,
            -9.814329,
        ],
        den: [
            1.0,
            19.651272,
            137.65776,
            434.5659,
            645.38727,
            429.00815,
            108.635,
            6.5702496,
            -0.060424414,
        ],
    };
    const TAIL_B: Ratio<Self, 7, 8> = Ratio {
        num: [
            -0.009864943,
            -0.79928327,
            -17.757956,
            -160.63638,
            -637.56647,
            -1025.0951,
            -483.5192,
        ],
        den: [
            1.0, 30.33806, 325.7925, 1536.7296, 3199.8582, 2553.0503, 474.52853, -22.440952,
        ],
    };
    const ERF: ErfBounds = ErfBounds {
        tiny: 0x3180_0000,
        small: 0x3f58_0000,
        near_one: 0x3fa0_0000,
        tail_split: 0x4036_db6d,
        one: 0x40c0_0000,
    };
    const LN2_HI: Self = 0.69314575;
    const LN2_LO: Self = 1.4286068e-06;
    const EXP_P: &'static [Self] = &[0.16666625, -0.0027667333];
    const EXP: ExpBounds = ExpBounds {
        far: 0x3f85_1593,
        near: 0x3eb1_7218,
        tiny: 0x3900_0000,
    };

    fn below(self, word: u32) -> bool {
        self.abs() < f32::from_bits(word)
    }
    fn truncated(self) -> Self {
        f32::from_bits(self.to_bits() & 0xffff_e000)
    }
    fn pow2(k: i32) -> Self {
        f32::from_bits((k.wrapping_add(127) as u32) << 23)
    }
    same_for_both_widths!(f32);
}
