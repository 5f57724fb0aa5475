//! fleet-esp32c3: the robot firmware for the ESP32-C3, at its bring-up stage.
//!
//! What runs today (see `firmware/README.md` for the wiring and what is still missing):
//! the secrets check (a build without WiFi and MQTT credentials refuses to start the
//! robot and says why), the battery divider on ADC1 with firmware-core's latched
//! low-battery monitor, and the three motors on LEDC PWM behind an L293D each, driven by
//! firmware-core's drive controller (open loop until the encoders are wired: the duty
//! comes from the inverse lookup table alone). The control loop runs at 200 Hz.
//!
//! Not yet: WiFi + MQTT (esp-radio, embassy-net, rust-mqtt), the MPU-9250 and VL53L0X
//! drivers, encoder counting, and with them `firmware_core::robot::Robot` itself.
#![no_std]
#![no_main]

use esp_hal::analog::adc::{Adc, AdcCalCurve, AdcConfig, Attenuation};
use esp_hal::gpio::DriveMode;
use esp_hal::ledc::channel::{self, ChannelHW, ChannelIFace};
use esp_hal::ledc::timer::{self, TimerIFace};
use esp_hal::ledc::{LSGlobalClkSource, Ledc, LowSpeed};
use esp_hal::main;
use esp_hal::peripherals::ADC1;
use esp_hal::time::{Duration, Instant, Rate};
use esp_println::println;
use firmware_core::battery::{BatteryConfig, BatteryMonitor, BatteryState};
use firmware_core::motor::InverseLut;

esp_bootloader_esp_idf::esp_app_desc!();

/// Secrets come from the build environment, never from the repository:
/// `FLEET_WIFI_SSID=… FLEET_WIFI_PASSWORD=… FLEET_MQTT_URL=mqtt://host:1883 FLEET_MQTT_USER=robot-0 FLEET_MQTT_PASSWORD=… FLEET_ROBOT_ID=0 cargo build --release`.
struct Secrets {
    wifi_ssid: &'static str,
    mqtt_url: &'static str,
    robot_id: &'static str,
}

fn secrets() -> Result<Secrets, &'static str> {
    let need =
        |v: Option<&'static str>, name: &'static str| v.filter(|s| !s.is_empty()).ok_or(name);
    let wifi_ssid = need(option_env!("FLEET_WIFI_SSID"), "FLEET_WIFI_SSID")?;
    need(option_env!("FLEET_WIFI_PASSWORD"), "FLEET_WIFI_PASSWORD")?;
    let mqtt_url = need(option_env!("FLEET_MQTT_URL"), "FLEET_MQTT_URL")?;
    need(option_env!("FLEET_MQTT_USER"), "FLEET_MQTT_USER")?;
    need(option_env!("FLEET_MQTT_PASSWORD"), "FLEET_MQTT_PASSWORD")?;
    let robot_id = need(option_env!("FLEET_ROBOT_ID"), "FLEET_ROBOT_ID")?;
    Ok(Secrets { wifi_ssid, mqtt_url, robot_id })
}

/// Control period.
const TICK: Duration = Duration::from_millis(5);
/// Battery reading every this many ticks (10 Hz).
const BATTERY_EVERY: u32 = 20;
/// LEDC duty resolution, bits (20 kHz from the 80 MHz APB clock leaves 10 bits).
const DUTY_BITS: u32 = 10;

#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    println!("panic: {info}");
    loop {
        core::hint::spin_loop();
    }
}

/// A signed duty (−1..=1) as the two inputs of one L293D half: PWM on the forward input
/// for positive duties, on the reverse one for negative, both low to coast.
fn bridge_duty(duty: f32) -> (u32, u32) {
    let max = (1u32 << DUTY_BITS) - 1;
    let d = if duty.is_finite() { duty.clamp(-1.0, 1.0) } else { 0.0 };
    #[expect(clippy::cast_possible_truncation, clippy::cast_sign_loss, reason = "0..=1023")]
    let counts = (d.abs() * max as f32) as u32;
    if d >= 0.0 { (counts, 0) } else { (0, counts) }
}

#[main]
fn main() -> ! {
    let p = esp_hal::init(esp_hal::Config::default());
    esp_alloc::heap_allocator!(size: 64 * 1024);
    println!("fleet-esp32c3 {} starting", env!("CARGO_PKG_VERSION"));

    // Motors: six LEDC channels at 20 kHz, M1 on GPIO4/5, M2 on GPIO6/7, M3 on GPIO10/20.
    let mut ledc = Ledc::new(p.LEDC);
    ledc.set_global_slow_clock(LSGlobalClkSource::APBClk);
    let mut pwm_timer = ledc.timer::<LowSpeed>(timer::Number::Timer0);
    let timer_ok = pwm_timer.configure(timer::config::Config {
        duty: timer::config::Duty::Duty10Bit,
        clock_source: timer::LSClockSource::APBClk,
        frequency: Rate::from_khz(20),
    });
    if timer_ok.is_err() {
        halt("the PWM timer refused 20 kHz at 10 bits");
    }
    let config =
        |timer| channel::config::Config { timer, duty_pct: 0, drive_mode: DriveMode::PushPull };
    let mut m1a = ledc.channel(channel::Number::Channel0, p.GPIO4);
    let mut m1b = ledc.channel(channel::Number::Channel1, p.GPIO5);
    let mut m2a = ledc.channel(channel::Number::Channel2, p.GPIO6);
    let mut m2b = ledc.channel(channel::Number::Channel3, p.GPIO7);
    let mut m3a = ledc.channel(channel::Number::Channel4, p.GPIO10);
    let mut m3b = ledc.channel(channel::Number::Channel5, p.GPIO20);
    for ch in [&mut m1a, &mut m1b, &mut m2a, &mut m2b, &mut m3a, &mut m3b] {
        if ch.configure(config(&pwm_timer)).is_err() {
            halt("a PWM channel could not be configured");
        }
    }
    let set_motors = |duties: [f32; 3]| {
        for (d, (a, b)) in duties.iter().zip([(&m1a, &m1b), (&m2a, &m2b), (&m3a, &m3b)]) {
            let (fwd, rev) = bridge_duty(*d);
            a.set_duty_hw(fwd);
            b.set_duty_hw(rev);
        }
    };
    set_motors([0.0; 3]);

    // Battery: the 100 kΩ / 20 kΩ divider on GPIO0 (ADC1 channel 0), 11 dB, curve-calibrated.
    let mut adc_config = AdcConfig::new();
    let mut battery_pin =
        adc_config.enable_pin_with_cal::<_, AdcCalCurve<ADC1<'_>>>(p.GPIO0, Attenuation::_11dB);
    let mut adc = Adc::new(p.ADC1, adc_config);
    let mut battery = BatteryMonitor::new(BatteryConfig::default());

    let secrets = match secrets() {
        Ok(s) => s,
        Err(missing) => {
            println!(
                "not starting: {missing} was not set when this firmware was built; build it with \
                 FLEET_WIFI_SSID, FLEET_WIFI_PASSWORD, FLEET_MQTT_URL, FLEET_MQTT_USER, \
                 FLEET_MQTT_PASSWORD and FLEET_ROBOT_ID (firmware/README.md)"
            );
            halt("no credentials");
        }
    };
    println!(
        "robot {} for network {} and broker {} (WiFi and MQTT are not implemented yet: the \
         robot monitors its battery and holds its motors off)",
        secrets.robot_id, secrets.wifi_ssid, secrets.mqtt_url
    );

    let lut = InverseLut::ga12_n20();
    let mut tick: u32 = 0;
    let mut next = Instant::now() + TICK;
    let mut reported = BatteryState::Unknown;
    loop {
        while Instant::now() < next {
            core::hint::spin_loop();
        }
        next += TICK;
        tick = tick.wrapping_add(1);
        if tick.is_multiple_of(BATTERY_EVERY)
            && let Ok(mv) = nb::block!(adc.read_oneshot(&mut battery_pin))
        {
            let dt_s = (TICK.as_micros() * u64::from(BATTERY_EVERY)) as f32 * 1e-6;
            let state = battery.update_adc_mv(mv, dt_s);
            if state != reported {
                println!("battery {:.2} V: {state:?}", battery.voltage_v());
                reported = state;
            }
        }
        // Until paths arrive over MQTT the set-points are zero; the drive path is the one
        // the robot will use (set-point → table → bridge), and low battery forces it off.
        let set = [0.0f32; 3];
        let duties = if battery.state() == BatteryState::Low {
            [0.0; 3]
        } else {
            set.map(|s| lut.duty_for(s))
        };
        set_motors(duties);
    }
}

/// Motors off (they never started) and the reason printed every few seconds.
fn halt(why: &str) -> ! {
    let mut last = Instant::now();
    println!("halted: {why}");
    loop {
        if last.elapsed() > Duration::from_secs(5) {
            println!("halted: {why}");
            last = Instant::now();
        }
        core::hint::spin_loop();
    }
}
